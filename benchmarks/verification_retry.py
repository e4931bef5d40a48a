#!/usr/bin/env python
"""Would a verification that can return to the search raise the surrogate's rates? (issue 10)

A Monte Carlo of the last stage of a surrogate study, in units of the seed sd (tau = 1), with the
benchmark's sd 2 / sd 5 geometry: the equivalence margin M = 0.8, the accuracy tolerance 0.4, and
L verification runs left after the search (the benchmark's median is 22-24). The calibrated set's
true offset from the target is b ~ N(0, (z s)^2): s the posterior sd the search stopped with
(log-normal around `--posterior-sd`, 0.23 measured, with a between-study spread `--spread`), z
the measured miscalibration of that sd (1.13 at sd 2).

- **one try** (what `run_verification` does at sd 2 and 5 now): one TOST of all L runs at alpha.
- **retry**: a futility look after n1 runs (|mean - T| > f M stops the first try; a futility look
  spends no alpha), else the TOST of all L runs at alpha1. After a futility stop the n1 runs join
  the model and a second set is verified on the L - n1 runs left at alpha2, its offset
  b2 ~ N(0, (z s2)^2) with 1/s2^2 = 1/s^2 + n1 (the n1 runs measured the first set) times
  `kappa` (> 1: the new set is not where those runs were). alpha1 + alpha2 = alpha (Bonferroni):
  the chance that a set outside the margin is called verified stays <= alpha over both tries.
- **retry, alpha each** (not a valid 95 % claim: up to 2 alpha): the ceiling of the idea.

- **split**: no retry, the budget after screening (48 runs at the benchmark's 60) shared between
  j search runs and L = 48 - j verification runs, the posterior sd at the set 1/sqrt(e j) with e
  fixed so that j = 24 gives `--posterior-sd`: where the two rates could meet for this z.

The TOST passes when |mean - T| + t(1 - a, n - 1) sd / sqrt(n) < M (the (1 - 2a) CI inside the
margin). Prints JSON: accuracy (final set within the tolerance), verified, false verification
(verified, yet outside the margin), the futility rate, and the false-pass rate of a set on the
margin edge in both tries (the worst case the alpha split must hold).

    python benchmarks/verification_retry.py [--draws 100000] [--runs-left 24]
"""

from __future__ import annotations

import argparse
import json
import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

MARGIN = 0.8  # the benchmark's equivalence margin max(0.5, 0.8 sd), in seed sds
TOLERANCE = 0.4  # its accuracy tolerance max(0.5, 0.4 sd)


@dataclass(frozen=True)
class Retry:
    first_look: int  # n1: runs before the futility look
    futility: float  # f: stop the first try when |mean - T| > f M
    alpha_first: float
    alpha_second: float
    kappa: float  # the second set's offset sd over the ideal 1/sqrt(1/s^2 + n1)


def tost_passes(runs: np.ndarray, alpha: float) -> np.ndarray:
    """Rows of `runs` (offsets from the target) whose TOST passes +-MARGIN at level alpha."""
    n = runs.shape[1]
    half_width = stats.t.ppf(1 - alpha, n - 1) * runs.std(axis=1, ddof=1) / np.sqrt(n)
    return np.abs(runs.mean(axis=1)) + half_width < MARGIN


def one_try(b: np.ndarray, runs_left: int, alpha: float, rng: np.random.Generator) -> dict:
    runs = rng.normal(b[:, None], 1.0, (b.size, runs_left))
    verified = tost_passes(runs, alpha)
    return summary(b, verified, np.zeros(b.size, bool))


def retry(b: np.ndarray, s: np.ndarray, z: float, runs_left: int, design: Retry, rng: np.random.Generator,
          second_offset: np.ndarray | None = None) -> dict:
    runs = rng.normal(b[:, None], 1.0, (b.size, runs_left))
    futile = np.abs(runs[:, :design.first_look].mean(axis=1)) > design.futility * MARGIN
    first = ~futile & tost_passes(runs, design.alpha_first)
    s2 = design.kappa / np.sqrt(1.0 / s**2 + design.first_look)  # the n1 runs measured the first set
    b2 = rng.normal(0.0, z * s2) if second_offset is None else second_offset
    runs2 = rng.normal(b2[:, None], 1.0, (b.size, runs_left - design.first_look))
    second = futile & tost_passes(runs2, design.alpha_second)
    return summary(np.where(futile, b2, b), first | second, futile)


def summary(final_offset: np.ndarray, verified: np.ndarray, futile: np.ndarray) -> dict:
    outside = np.abs(final_offset) > MARGIN
    return {"accuracy": round(float(np.mean(np.abs(final_offset) < TOLERANCE)), 3),
            "verified": round(float(verified.mean()), 3),
            "false_verified": round(float(np.mean(verified & outside)), 4),
            "futility_stops": round(float(futile.mean()), 3)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=100_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--runs-left", type=int, default=24, help="verification runs after the search (L)")
    ap.add_argument("--posterior-sd", type=float, default=0.23, help="median posterior sd at the set, seed sds")
    ap.add_argument("--spread", type=float, default=0.3, help="log-sd of the posterior sd between studies")
    ap.add_argument("--z", type=float, default=1.13, help="error / posterior sd, its sd (1 = calibrated)")
    ap.add_argument("--alpha", type=float, default=0.05)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    s = a.posterior_sd * np.exp(rng.normal(0.0, a.spread, a.draws))
    b = rng.normal(0.0, a.z * s)
    rows = [{"design": "one try", **one_try(b, a.runs_left, a.alpha, rng)}]
    edge = np.full(a.draws, MARGIN)
    for n1 in (8, 10, 12):
        for f in (0.6, 0.75, 1.0):
            for alpha_first in (a.alpha * 0.8, a.alpha * 0.5, a.alpha):
                alpha_second = a.alpha - alpha_first if alpha_first < a.alpha else a.alpha
                for kappa in (1.0, 1.4):
                    design = Retry(n1, f, alpha_first, alpha_second, kappa)
                    row = retry(b, s, a.z, a.runs_left, design, rng)
                    worst = retry(edge, s, a.z, a.runs_left, design, rng, second_offset=edge)
                    rows.append({"design": "retry" if alpha_first < a.alpha else "retry, alpha each (invalid)",
                                 "first_look": n1, "futility_margins": f, "alpha_first": round(alpha_first, 4),
                                 "alpha_second": round(alpha_second, 4), "kappa": kappa, **row,
                                 "false_pass_at_edge": worst["verified"]})
    split = []
    efficiency = 1.0 / (24 * a.posterior_sd**2)  # information per search run at the set, seed-sd units
    for runs_left in range(12, 33, 2):
        s_split = a.posterior_sd * math.sqrt(24 / (48 - runs_left)) * np.exp(rng.normal(0.0, a.spread, a.draws))
        row = one_try(rng.normal(0.0, a.z * s_split), runs_left, a.alpha, rng)
        split.append({"search_runs": 48 - runs_left, "verification_runs": runs_left,
                      "posterior_sd": round(1.0 / math.sqrt(efficiency * (48 - runs_left)), 3),
                      "accuracy": row["accuracy"], "verified": row["verified"]})
    valid = [r for r in rows if r["design"] == "retry"]
    best = max(valid, key=lambda r: (r["verified"], r["accuracy"]))
    print(json.dumps({"benchmark": "verification_retry", "draws": a.draws, "runs_left": a.runs_left,
                      "posterior_sd": a.posterior_sd, "spread": a.spread, "z": a.z, "alpha": a.alpha,
                      "margin_sd": MARGIN, "tolerance_sd": TOLERANCE, "one_try": rows[0], "best_valid_retry": best,
                      "best_invalid_retry": max((r for r in rows if "invalid" in r["design"]),
                                                key=lambda r: (r["verified"], r["accuracy"])),
                      "split": split, "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
