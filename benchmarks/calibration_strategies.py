#!/usr/bin/env python
"""Both calibration strategies on analytic stand-ins of the repose test (issue 10, item 6).

Responses of our own (six factors on the paper's Table 2 ranges, two to four of them matter,
polynomial and non-polynomial, with interactions), seeded Gaussian seed noise of sd 0.25, 2 and
5 deg, the same responses and study seeds for both strategies. Each study runs the whole
machinery (`run_study`: store, seeds, verification at fresh seeds) with the inline executor and
a batch of 2 (the 2-core machine). Per strategy and noise level it prints:

- accuracy rate: the noise-free angle at the calibrated set within max(0.5, 0.4 sd) of the target
  (the set the study reports: after a failed verification the surrogate's revised one, not
  verified); `tested_accuracy_rate` the same at the set the verification tested;
- verification rate and false-verification rate (verified, yet the noise-free angle lies outside
  the margin), the equivalence margin set to max(0.5, 0.8 sd) deg;
- median and maximum runs used (verification included);
- the verification rate's 95 % Wilson interval (`verification_rate_ci95`: a 120-study block has a
  standard error of about 0.035, so a block's rate is a draw, not the strategy's rate), and for
  the surrogate its stop rule's own forecast at the stop, P(placed within its margin and
  verified), averaged over the studies (`mean_forecast`).

The paper chain decides `verified` by its own one-sample t-test (5 runs, as the paper); the TOST
on those same 5 runs is printed beside it (`equivalence_on_paper_runs`).

Two families of responses: the `tuning` set (quadratic, saturating, arctan, exp_interaction: the
surrogate's stop rule and noise handling were tuned on these, with study seeds 1000-1009) and the
`heldout` set (eight shapes written afterwards and never used to tune it: one dominant factor,
four that interact strongly, a target only a corner reaches, a non-monotone factor, "small"
factors that are not small, a plateau just above the target, X1 and X6 as the factors that matter,
a box whose middle is 9 deg from the target). The JSON names the sets and responses it ran.

    python benchmarks/calibration_strategies.py [--seeds 10] [--noise 0.25 2 5] [--jobs 2]
        [--responses tuning|heldout|all|NAME ...] [--strategies surrogate paper]
        [--margin DEG] [--max-runs N] [--shared-noise] [--surrogate-options JSON]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import statistics
import sys
import tempfile
import time
import zlib
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

TARGET = 32.62
# the paper's Table 2: the six contact parameters and their ranges
TABLE2 = [("tea_tea_restitution", 0.01, 0.09), ("tea_tea_static_friction", 0.8, 1.0),
          ("tea_tea_rolling_friction", 0.01, 0.2), ("tea_pvc_restitution", 0.01, 0.2),
          ("tea_pvc_static_friction", 0.6, 0.8), ("tea_pvc_rolling_friction", 0.01, 0.05)]
NAMES = [n for n, _, _ in TABLE2]


def coded(params: dict) -> np.ndarray:
    # c = 2 (x - mid) / (high - low)
    return np.array([2.0 * (params[n] - 0.5 * (lo + hi)) / (hi - lo) for n, lo, hi in TABLE2])


def noise_free(shape: str, params: dict) -> float:
    """The response surfaces (coded units c1..c6 = X1..X6); the last terms are the factors that
    hardly matter."""
    c1, c2, c3, c4, c5, c6 = coded(params)
    small = 0.2 * c1 - 0.15 * c4 + 0.1 * c6
    if shape == "quadratic":  # polynomial: X2, X3, X5 matter, two interactions, curvature
        return 33.0 + 4.0 * c2 + 3.0 * c3 + 2.0 * c5 + 1.5 * c2 * c3 - 1.0 * c3 * c5 - 1.5 * c5**2 + 0.8 * c2**2 + small
    if shape == "saturating":  # logistic in a combination of X2 and X3 (and their product): 2 matter
        return 24.0 + 18.0 / (1.0 + math.exp(-1.6 * (c2 + 0.8 * c3 + 0.5 * c2 * c3 + 0.3))) + small
    if shape == "arctan":  # a friction-angle shape: atan of a sum with an interaction, 4 matter
        mu = 0.62 + 0.14 * c2 + 0.10 * c3 + 0.07 * c5 + 0.05 * c2 * c5 + 0.04 * c6 - 0.03 * c3**2
        return math.degrees(math.atan(mu)) + 0.2 * c1 - 0.15 * c4
    if shape == "exp_interaction":  # exponential approach in X2 scaled by X3, a sine in X4: 3 matter
        return 28.0 + 7.0 * (1.0 - math.exp(-1.2 * (c2 + 1.0))) * (1.0 + 0.3 * c3) + 3.0 * math.sin(1.3 * c4) \
            + 0.2 * c1 + 0.1 * c5 - 0.1 * c6
    return heldout_free(shape, params)


def response(params: dict, seed: int, out_dir=None, *, shape: str, noise_sd: float, shared_noise: bool = False) -> dict:
    """The runner: noise-free surface + N(0, noise_sd), seeded by the run's seed and (unless
    shared_noise) the response's name. A study's run seeds follow from the study seed alone, so
    with shared noise every response at one study seed draws the same noise sequence, and the
    rates over 12 responses x 10 seeds rest on ~10 independent draws (measured: seed 1004 failed
    verification on 10 of 12 responses at sd 2); per-response streams keep each study's noise the
    same N(0, sd^2) and make the studies independent."""
    rng = np.random.default_rng([seed] if shared_noise else [seed, zlib.crc32(shape.encode())])
    return {"angle_deg": noise_free(shape, params) + float(rng.normal(0.0, noise_sd)),
            "runner": "calibration_strategies (analytic, not DEM)"}


def heldout_free(shape: str, params: dict) -> float:
    """The held-out family: written after the strategy was tuned on the four above, never used to
    tune it (coded units c1..c6 = X1..X6). Each is a kind of response a repose angle can take that
    the tuning set lacks."""
    c1, c2, c3, c4, c5, c6 = coded(params)
    if shape == "dominant_x1":  # one factor dominates (X1, a restitution); the rest hardly matter
        return 29.5 + 7.0 * c1 - 0.3 * c2 + 0.25 * c3 + 0.15 * c5 - 0.1 * c4 + 0.1 * c6
    if shape == "four_interacting":  # X2, X4, X5, X6 matter, with interactions as large as the effects
        return 32.0 + 2.5 * c2 + 2.0 * c4 + 1.8 * c5 - 1.5 * c6 + 2.0 * c2 * c4 - 1.5 * c5 * c6 + 1.2 * c2 * c5 \
            + 0.15 * c1 + 0.1 * c3
    if shape == "corner_only":  # only the (+X2, +X3) corner reaches the target (edge of the box)
        return 38.5 - 3.0 * c2 - 2.5 * c3 - 1.0 * c2 * c3 + 0.2 * c1 - 0.2 * c5 + 0.1 * c6
    if shape == "non_monotone":  # strongly curved: rises, then falls along X2; X3 and X5 add
        return 35.0 + 3.0 * c2 - 4.5 * c2**2 + 1.5 * c3 + 2.0 * c5 - 0.6 * c3 * c5 + 0.15 * c4
    if shape == "small_not_small":  # X2, X3 lead; X1, X4, X6 add 1-1.5 deg each, one of them curved
        return 31.0 + 3.5 * c2 + 2.5 * c3 + 1.0 * c4 - 0.9 * c6 + 1.3 * (1.0 - c1**2) + 0.5 * c2 * c3 + 0.2 * c5
    if shape == "plateau_shoulder":  # saturates over the middle just above the target; it drops near -X2
        return 34.2 - 9.0 * math.exp(-4.0 * (c2 + 1.0)) * (1.0 - 0.25 * c5) + 0.8 * c3 + 0.1 * c1 - 0.1 * c6
    if shape == "x1_x6":  # different factors matter: X1 and X6 (with an interaction, curvature)
        return 32.0 + 3.0 * c1 + 2.5 * c6 + 1.2 * c1 * c6 - 1.0 * c6**2 + 0.2 * c2 + 0.15 * c3 - 0.1 * c5
    if shape == "far_middle":  # the middle of the box lies 9 deg above the target; the low corner reaches it
        return 41.5 + 6.0 * c2 + 5.0 * c3 + 1.0 * c2 * c3 - 0.8 * c3**2 + 0.2 * c4 - 0.15 * c6
    raise ValueError(f"unknown shape {shape}")


# the set the strategy was tuned on, and the held-out set it was never tuned on
TUNING = ("quadratic", "saturating", "arctan", "exp_interaction")
HELDOUT = ("dominant_x1", "four_interacting", "corner_only", "non_monotone", "small_not_small",
           "plateau_shoulder", "x1_x6", "far_middle")
SHAPES = TUNING + HELDOUT
RESPONSE_SETS = {"tuning": TUNING, "heldout": HELDOUT, "all": SHAPES}


def margin_for(noise_sd: float, margin: float | None = None) -> float:
    """The equivalence margin: max(0.5, 0.8 sd) (issue 10), or the one given (--margin)."""
    return margin if margin is not None else max(0.5, 0.8 * noise_sd)


def tolerance_for(noise_sd: float, margin: float | None = None) -> float:
    """Accuracy tolerance: max(0.5, 0.4 sd) (issue 10); with a margin given, half of it (the
    placement margin the strategy aims for)."""
    return margin / 2 if margin is not None else max(0.5, 0.4 * noise_sd)


def config(strategy: str, shape: str, noise_sd: float, seed: int, margin: float | None = None,
           max_runs: int = 60, shared_noise: bool = False, options: dict | None = None) -> dict:
    margin = margin_for(noise_sd, margin)
    data = {
        "runner": "calibration_strategies:response",
        "runner_options": {"shape": shape, "noise_sd": noise_sd, "shared_noise": shared_noise},
        "study": {"name": f"{strategy}-{shape}-{noise_sd:g}-{seed}", "seed": seed},
        "materials": {"tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
                      "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45}},
        "target": {"angle_deg": TARGET},
        "factors": [{"name": n, "low": lo, "high": hi} for n, lo, hi in TABLE2],
        "verification": {"margin_deg": margin},
    }
    if strategy == "surrogate":
        data["strategy"] = {"name": "surrogate", "max_runs": max_runs, "batch": 2, **(options or {})}
    else:
        data["strategy"] = {"name": "paper"}
        data["execution"] = {"on_failure": "continue"}
    return data


def one_study(job: tuple[str, str, float, int, float | None, int, bool, dict]) -> dict:
    strategy, shape, noise_sd, seed, margin_given, max_runs, shared_noise, options = job
    sys.path.insert(0, str(Path(__file__).resolve().parent))
    from demcal.doe import equivalence_test
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    margin = margin_for(noise_sd, margin_given)
    tolerance = tolerance_for(noise_sd, margin_given)
    cfg = parse_study_config(config(strategy, shape, noise_sd, seed, margin_given, max_runs, shared_noise,
                                    options))
    started = time.perf_counter()
    out: dict = {"strategy": strategy, "shape": shape, "noise_sd": noise_sd, "seed": seed}
    with tempfile.TemporaryDirectory() as tmp:
        try:
            result = run_study(cfg, Path(tmp) / "study", inline=True)
        except Exception as exc:  # noqa: BLE001 -- a study that stops counts as inaccurate and unverified
            out.update({"error": f"{type(exc).__name__}: {str(exc)[:200]}", "accurate": False, "verified": False,
                        "false_verified": False, "runs": None})
            return out
        from demcal.study.store import StudyStore

        with StudyStore(Path(tmp) / "study") as store:
            runs = len([r for r in store.runs() if r.status in ("finished", "failed")])
    truth = noise_free(shape, result.calibrated)
    error = truth - TARGET
    verified = bool(result.verified)
    values = result.verification["values_deg"]
    out.update({"runs": runs, "calibrated_error_deg": float(error), "accurate": bool(abs(error) <= tolerance),
                "verified": verified, "false_verified": bool(verified and abs(error) > margin),
                "verification_n": len(values), "wall_s": time.perf_counter() - started,
                "significant": list(result.significant)})
    # the set the verification tested: the calibrated one, unless the strategy revised it after a
    # failed verification (then the calibrated set is the revised one, reported not verified)
    tested = noise_free(shape, result.verification["params"]) - TARGET
    out.update({"revised": result.revised, "tested_error_deg": float(tested),
                "tested_accurate": bool(abs(tested) <= tolerance)})
    if strategy == "paper":
        tost = equivalence_test(values, TARGET, margin)
        out["equivalence_on_paper_runs"] = bool(tost.equivalent)
        out["false_equivalence_on_paper_runs"] = bool(tost.equivalent) and abs(error) > margin
    else:
        u = result.calibration.uncertainty
        out.update({"stop": u.get("stop"), "seed_sd_estimate_deg": u.get("seed_sd_deg"),
                    "posterior_sd_deg": u.get("posterior_sd_deg"),
                    # the stop rule's own forecast: P(placed within its margin and verified) at the stop
                    "forecast": u.get("success_probability"),
                    # the verification's noise check sent its first runs back to the search
                    "searched_again": any(d.what == "search again" for d in result.calibration.decisions)})
    return out


def wilson(successes: int, n: int) -> list[float] | None:
    """The 95 % Wilson score interval of a rate (statsmodels)."""
    from statsmodels.stats.proportion import proportion_confint

    return [round(float(v), 3) for v in proportion_confint(successes, n, alpha=0.05, method="wilson")] if n else None


def group_rates(group: list[dict]) -> dict:
    """Accuracy and verification rates of a group of studies (a response, a response set)."""
    return {key: round(sum(r[flag] for r in group) / len(group), 3)
            for key, flag in (("accuracy_rate", "accurate"), ("verification_rate", "verified"))}


def summarise(rows: list[dict], strategy: str, noise_sd: float, margin_given: float | None = None,
              max_runs: int = 60) -> dict:
    n = len(rows)
    margin, tolerance = margin_for(noise_sd, margin_given), tolerance_for(noise_sd, margin_given)
    runs = [r["runs"] for r in rows if r.get("runs") is not None]
    rate = lambda key: round(sum(bool(r.get(key)) for r in rows) / n, 3) if n else None  # noqa: E731
    outside = [r for r in rows if "calibrated_error_deg" in r and abs(r["calibrated_error_deg"]) > margin]
    summary = {
        "strategy": strategy, "noise_sd_deg": noise_sd, "studies": n,
        "margin_deg": margin, "accuracy_tolerance_deg": tolerance,
        "accuracy_rate": rate("accurate"), "verification_rate": rate("verified"),
        # the accuracy of the sets the verification tested, before any revision after a failed one
        "tested_accuracy_rate": rate("tested_accurate"), "revised": sum(bool(r.get("revised")) for r in rows),
        "searched_again": sum(bool(r.get("searched_again")) for r in rows),
        "verification_rate_ci95": wilson(sum(bool(r.get("verified")) for r in rows), n),
        "false_verification_rate": rate("false_verified"),
        "false_verification_among_outside": (round(sum(r["false_verified"] for r in outside) / len(outside), 3)
                                             if outside else None),
        "outside_margin": len(outside),
        "median_runs": statistics.median(runs) if runs else None, "max_runs": max(runs) if runs else None,
        "median_abs_error_deg": round(statistics.median(abs(r["calibrated_error_deg"]) for r in rows
                                                        if "calibrated_error_deg" in r), 3) if runs else None,
        "max_abs_error_deg": round(max(abs(r["calibrated_error_deg"]) for r in rows if "calibrated_error_deg" in r), 3)
        if runs else None,
        "errors": [r["error"] for r in rows if "error" in r][:3],
        "by_shape": {shape: {**group_rates(group),
                             "median_runs": statistics.median([r["runs"] for r in group if r.get("runs")] or [0])}
                     for shape in sorted({r["shape"] for r in rows})
                     for group in [[r for r in rows if r["shape"] == shape]]},
        # the tuning set against the held-out one: what the strategy does on responses it was not tuned on
        "by_set": {name: {"studies": len(group), **group_rates(group),
                          "verification_rate_ci95": wilson(sum(r["verified"] for r in group), len(group))}
                   for name, shapes in (("tuning", TUNING), ("heldout", HELDOUT))
                   for group in [[r for r in rows if r["shape"] in shapes]] if group},
    }
    if strategy == "paper":
        summary["equivalence_on_paper_runs_rate"] = rate("equivalence_on_paper_runs")
        summary["false_equivalence_on_paper_runs_rate"] = rate("false_equivalence_on_paper_runs")
    else:
        summary["targets"] = {"accuracy_rate >= 0.9": summary["accuracy_rate"] >= 0.9,
                              "verification_rate >= 0.8": summary["verification_rate"] >= 0.8,
                              "false_verification_rate <= 0.05": summary["false_verification_rate"] <= 0.05,
                              f"max_runs <= {max_runs}": (summary["max_runs"] or 0) <= max_runs}
        if noise_sd <= 0.25:
            summary["targets"]["median_runs <= 25"] = (summary["median_runs"] or 0) <= 25
        estimates = [r["seed_sd_estimate_deg"] for r in rows if r.get("seed_sd_estimate_deg")]
        summary["median_seed_sd_estimate_deg"] = round(statistics.median(estimates), 3) if estimates else None
        # the stop rule's forecast P(placed and verified), averaged: beside the verification rate, whether
        # the strategy knows its chances at this noise and budget
        forecasts = [r["forecast"] for r in rows if r.get("forecast") is not None]
        summary["mean_forecast"] = round(statistics.fmean(forecasts), 3) if forecasts else None
        summary["stops"] = {k: sum(r.get("stop") == k for r in rows) for k in ("reached", "balanced", "budget", "unreachable")}
    return summary


def _options(text: str) -> dict:
    """--surrogate-options: a JSON object of surrogate strategy keys (name, max_runs and batch are the
    benchmark's own)."""
    try:
        value = json.loads(text)
    except json.JSONDecodeError as exc:
        raise argparse.ArgumentTypeError(f"not JSON ({exc}); give an object such as '{{\"trend\": true}}'") from None
    if not isinstance(value, dict):
        raise argparse.ArgumentTypeError("give a JSON object of [strategy] keys, such as '{\"trend\": true}'")
    taken = sorted(set(value) & {"name", "max_runs", "batch"})
    if taken:
        raise argparse.ArgumentTypeError(f"{', '.join(taken)}: set by the benchmark itself (--max-runs; batch 2); leave "
                                         "them out")
    from pydantic import ValidationError

    from demcal.study.strategies.surrogate import Options

    try:  # checked once, before any study, by the strategy's own options model
        Options(**value)
    except ValidationError as exc:
        raise argparse.ArgumentTypeError("; ".join(f"{'.'.join(map(str, e['loc']))}: {e['msg']}"
                                                   for e in exc.errors())) from None
    return value


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=10, help="study seeds per response and noise level")
    ap.add_argument("--noise", type=float, nargs="+", default=[0.25, 2.0, 5.0])
    ap.add_argument("--responses", nargs="+", default=["tuning"], choices=[*RESPONSE_SETS, *SHAPES],
                    help="response names or sets: tuning (the four the strategy was tuned on), heldout (the "
                         "eight it never was), all")
    ap.add_argument("--strategies", nargs="+", default=["surrogate", "paper"], choices=["surrogate", "paper"])
    ap.add_argument("--jobs", type=int, default=2, help="parallel processes (one study each)")
    ap.add_argument("--margin", type=float, default=None,
                    help="equivalence margin (deg) for every noise level instead of max(0.5, 0.8 sd); the accuracy "
                         "tolerance is then half of it")
    ap.add_argument("--max-runs", type=int, default=60, help="the surrogate's strategy.max_runs (runs in all)")
    ap.add_argument("--first-seed", type=int, default=1000)
    ap.add_argument("--shared-noise", action="store_true",
                    help="every response at one study seed draws the same noise (the benchmark before 15 Dec 2026 "
                         "evening); default: a noise stream per response, so the studies are independent")
    ap.add_argument("--progress", action="store_true", help="print each finished study as a JSON line on stderr")
    ap.add_argument("--rows", type=Path, default=None, help="also write every study's row to this JSON file")
    ap.add_argument("--surrogate-options", type=_options, default={}, metavar="JSON",
                    help="more [strategy] keys for the surrogate, as a JSON object, e.g. '{\"trend\": true}' or "
                         "'{\"kernel_nu\": 1.5}' (checked by the strategy's own options model)")
    a = ap.parse_args()
    a.sets = [r for r in a.responses if r in RESPONSE_SETS]
    a.responses = list(dict.fromkeys(s for r in a.responses for s in RESPONSE_SETS.get(r, (r,))))
    jobs = [(strategy, shape, noise, a.first_seed + i, a.margin, a.max_runs, a.shared_noise, a.surrogate_options)
            for strategy in a.strategies for noise in a.noise for shape in a.responses for i in range(a.seeds)]
    started = time.perf_counter()
    load_start = list(os.getloadavg())
    rows = []
    with ProcessPoolExecutor(max_workers=a.jobs) as pool:
        for row in pool.map(one_study, jobs, chunksize=1):
            rows.append(row)
            if a.progress:  # one line per finished study on stderr
                print(json.dumps({k: row.get(k) for k in ("strategy", "shape", "noise_sd", "seed", "runs", "stop",
                                                          "calibrated_error_deg", "accurate", "verified",
                                                          "verification_n", "seed_sd_estimate_deg", "error")},
                                 default=str), file=sys.stderr, flush=True)
    results = [summarise([r for r in rows if r["strategy"] == s and r["noise_sd"] == noise], s, noise, a.margin,
                         a.max_runs)
               for s in a.strategies for noise in a.noise]
    out = {"benchmark": "calibration_strategies", "target_deg": TARGET, "response_sets": a.sets,
           "responses": a.responses,
           "tuning_set": [s for s in a.responses if s in TUNING], "heldout_set": [s for s in a.responses if s in HELDOUT],
           "seeds_per_response": a.seeds, "study_seeds": [a.first_seed, a.first_seed + a.seeds - 1],
           "batch": 2, "surrogate_max_runs": a.max_runs, "noise_streams": "shared" if a.shared_noise else "per response", "margin_given_deg": a.margin,
           "surrogate_options": a.surrogate_options, "results": results,
           "wall_time_s": round(time.perf_counter() - started, 1),
           "date": time.strftime("%Y-%m-%d %H:%M"),
           "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(), "jobs": a.jobs,
                       "load_average_start": load_start, "load_average_end": list(os.getloadavg())}}
    if a.rows:
        a.rows.write_text(json.dumps(rows, indent=1, default=str))
    print(json.dumps(out, indent=2, default=str))


if __name__ == "__main__":
    main()
