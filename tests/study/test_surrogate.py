"""The surrogate strategy on a planted noisy surface (the analytic runner): it calibrates, stops by
its rule, records why each run was chosen, reports its uncertainty; its options are checked
before any run; kill -9 mid-sequence and resume gives the same calibrated set; a Dask cluster
runs its batches."""

from __future__ import annotations

import copy
import os
import signal
import sqlite3
import subprocess
import sys
import time

import pytest

from demcal.study.runners import planted_response
from demcal.study.store import StudyStore
from study_helpers import PLANTED, TABLE2, calibrate_error_line, study_dict, write_toml

# a noisy planted surface whose target lies inside the box (X2, X3, X5 matter, with an interaction)
NOISY = {**copy.deepcopy(PLANTED), "intercept": 32.0, "noise_sd": 0.6,
         "linear": {**PLANTED["linear"], "tea_tea_static_friction": 2.0, "tea_tea_rolling_friction": 1.5,
                    "tea_pvc_static_friction": 1.0},
         "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 0.6}}
MARGIN = 1.0


def surrogate_study(**changes) -> dict:
    data = study_dict(runner_options=copy.deepcopy(NOISY), strategy={"name": "surrogate", "max_runs": 60, "batch": 2},
                      verification={"margin_deg": MARGIN}, study={"name": "surrogate", "seed": 5})
    for key, value in changes.items():
        data[key] = {**data[key], **value} if isinstance(value, dict) and isinstance(data.get(key), dict) else value
    return data


def noise_free(params: dict, options: dict = NOISY) -> float:
    return planted_response(params, 0, None, **{**options, "noise_sd": 0.0})["angle_deg"]


@pytest.fixture(scope="module")
def surrogate_run(tmp_path_factory):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    directory = tmp_path_factory.mktemp("surrogate") / "study"
    result = run_study(parse_study_config(surrogate_study()), directory, inline=True)
    with StudyStore(directory) as store:
        stages = {s["name"]: s for s in store.stages()}
        runs = store.runs()
    return result, stages, runs, directory


def test_the_surrogate_calibrates_a_planted_noisy_surface(surrogate_run):
    result, stages, runs, _ = surrogate_run
    assert result.strategy == "surrogate"
    assert {"tea_tea_static_friction", "tea_tea_rolling_friction"} <= set(result.significant)
    # the noise-free angle at the calibrated set lies within the placement margin (half the verification's)
    assert abs(noise_free(result.calibrated) - 32.62) < MARGIN / 2
    u = result.calibration.uncertainty
    # stopped by its rule: sure enough of ending placed and verified ("reached"), or more search
    # would cost more runs per verified calibration than it saves ("balanced"); not the budget
    assert u["stop"] in ("reached", "balanced") and u["probability"] >= 0.9 and u["success_probability"] >= 0.85
    assert 0.3 < u["seed_sd_deg"] < 1.0  # the planted seed sd is 0.6
    assert 0 < u["posterior_sd_deg"] < MARGIN / 2
    # the calibrated set is one of many: each searched factor's range along the target contour
    assert set(u["contour_ranges"]) == set(result.significant)
    ranges = {n: (lo, hi) for n, lo, hi in TABLE2}
    for name, (low, high) in u["contour_ranges"].items():
        assert ranges[name][0] - 1e-9 <= low < high <= ranges[name][1] + 1e-9
    # the non-significant factors sit at their middle level
    middles = {n: 0.5 * (lo + hi) for n, lo, hi in TABLE2}
    for name in set(middles) - set(result.significant):
        assert result.calibrated[name] == pytest.approx(middles[name])
    # verified by the equivalence test at fresh seeds, the t-test reported beside it
    v = result.verification
    assert v["decided_by"] == "equivalence" and v["verified"] and v["equivalence"]["equivalent"]
    assert v["margin_deg"] == MARGIN and "p" in v["test"]
    # at most max_runs in all, the sequence in batches of 2 after the 12 screening runs
    assert len(runs) <= 60 and sum(r.stage == "screening" for r in runs) == 12


def test_every_run_of_the_sequence_says_why(surrogate_run):
    _, stages, runs, _ = surrogate_run
    surrogate = stages["surrogate"]
    sequence = surrogate["sequence"]
    assert sequence and [s["point"] for s in sequence] == list(range(1, len(sequence) + 1))
    assert {s["kind"] for s in sequence} <= {"candidate", "replicate", "variance"}
    assert sequence[0]["kind"] == "candidate" and sequence[1]["kind"] == "replicate"  # the noise is measured
    assert all(s["reason"] and s["angles_deg"] for s in sequence)
    assert [s["batch"] for s in sequence] == sorted(s["batch"] for s in sequence)
    whats = [d["what"] for d in surrogate["decisions"]]
    for what in ("surrogate inputs", "placement margin", "batch size", "stop", "calibrated set"):
        assert what in whats
    model = surrogate["result"]["model"]
    assert "Matern" in model["kernel"] and "WhiteKernel" in model["kernel"] and len(model["length_scales"]) == 6
    # the report's GP maps: every pair of searched factors, mean and sd on a grid
    grids = surrogate["result"]["grids"]
    k = len(surrogate["result"]["active"])
    assert len(grids) == k * (k - 1) // 2 and all(len(g["mean"]) == len(g["sd"]) == 31 for g in grids)


def test_batch_fill_replicates_a_candidate_already_run(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    # the REML-corrected noise nodes keep this study searching until its candidate returns to a
    # setting already run (with the default profile nodes it stops before any batch does)
    data = surrogate_study(strategy={"name": "surrogate", "max_runs": 40, "batch": 2, "batch_fill": "replicates",
                                     "noise_posterior": "corrected"})
    result = run_study(parse_study_config(data), tmp_path / "study", inline=True)
    assert abs(noise_free(result.calibrated) - 32.62) < MARGIN  # still calibrates
    with StudyStore(tmp_path / "study") as store:
        sequence = {s["name"]: s for s in store.stages()}["surrogate"]["sequence"]
    batches: dict[int, list[dict]] = {}
    for s in sequence:
        batches.setdefault(s["batch"], []).append(s)
    seen: set[tuple] = set()
    replicated = 0
    for number in sorted(batches):
        batch = batches[number]
        key = tuple(sorted(batch[0]["params"].items()))
        if key in seen:  # the candidate is a setting already run: the batch measures it again
            assert all(tuple(sorted(s["params"].items())) == key and s["kind"] == "replicate" for s in batch)
            replicated += 1
        seen.update(tuple(sorted(s["params"].items())) for s in batch)
    assert replicated >= 1
    # a new candidate still gets its replicate (the noise measured) or a variance-reducing point
    assert any(b[0]["kind"] == "candidate" for b in batches.values())


def test_verification_seeds_are_never_used_elsewhere(surrogate_run):
    _, _, runs, _ = surrogate_run
    verification = {r.seed for r in runs if r.stage == "verification"}
    others = {r.seed for r in runs if r.stage != "verification"}
    assert verification and not verification & others
    assert len(verification) == sum(r.stage == "verification" for r in runs)


def test_the_budget_stop_says_how_many_runs_it_would_take(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    noisy = {**NOISY, "noise_sd": 3.0}
    data = surrogate_study(runner_options=noisy, strategy={"name": "surrogate", "max_runs": 24, "batch": 2},
                           verification={"margin_deg": 1.0, "max_runs": 8})
    result = run_study(parse_study_config(data), tmp_path / "s", inline=True)
    with StudyStore(tmp_path / "s") as store:
        runs = store.runs()
        stop = next(d for d in store.stage("surrogate")["decisions"] if d["what"] == "stop")
    assert stop["value"] == "budget"
    assert "strategy.max_runs = 24 is spent" in stop["reason"] and "would reach it: strategy.max_runs = " in stop["reason"]
    needed = int(stop["reason"].split("would reach it: strategy.max_runs = ")[1].split()[0])
    assert needed > 24
    assert len(runs) <= 24 and not result.verified


def test_an_unreachable_target_stops_early_and_says_so(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    high = {**NOISY, "intercept": 45.0, "noise_sd": 0.3}  # every setting gives 40-50 deg
    result = run_study(parse_study_config(surrogate_study(runner_options=high)), tmp_path / "s", inline=True)
    assert result.calibration.uncertainty["stop"] == "unreachable"
    with StudyStore(tmp_path / "s") as store:
        stop = next(d for d in store.stage("surrogate")["decisions"] if d["what"] == "stop")
        runs = store.runs()
    assert "outside what the box can give" in stop["reason"] and "bracket the target" in stop["reason"]
    assert len(runs) < 30 and not result.verified


def test_a_box_where_nothing_matters_and_every_setting_is_on_target_verifies(tmp_path):
    """No factor has an effect and the whole box gives the target: the screening falls back to its
    largest contributions (noise), the GP must learn a flat surface, and the study must still stop
    and verify rather than search the noise to the budget."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    flat = {**NOISY, "intercept": 32.62, "linear": {}, "interactions": {}, "noise_sd": 0.6}
    result = run_study(parse_study_config(surrogate_study(runner_options=flat)), tmp_path / "s", inline=True)
    with StudyStore(tmp_path / "s") as store:
        runs = store.runs()
        significant = next(d for d in store.stage("screening")["decisions"] if d["what"] == "significant factors")
    assert len(significant["value"]) >= 2  # a search slice of the fallback's size, whatever the noise picked
    assert result.verified and result.verification["decided_by"] == "equivalence"
    assert result.calibration.uncertainty["stop"] in ("reached", "balanced")
    assert len(runs) < 60


def step_response(params: dict, seed: int, out_dir=None, *, noise_sd: float) -> dict:
    """A response with a jump: 30 deg + 5 deg once X2 passes 0.2 (coded) + 1 deg per coded X3, so no
    setting gives 31-34 deg, and the target (32.62) lies in the gap, 1.4-1.6 deg from either side."""
    import numpy as np

    from demcal.doe.factors import Factor

    factors = {name: Factor(name, low, high) for name, low, high in TABLE2}
    c2 = float(factors["tea_tea_static_friction"].to_coded(params["tea_tea_static_friction"]))
    c3 = float(factors["tea_tea_rolling_friction"].to_coded(params["tea_tea_rolling_friction"]))
    angle = 30.0 + (5.0 if c2 > 0.2 else 0.0) + 1.0 * c3
    return {"angle_deg": angle + float(np.random.default_rng([seed, 7]).normal(0.0, noise_sd))}


def test_a_target_inside_a_jump_of_the_response_is_never_verified(tmp_path):
    """A smooth GP bridges a jump and predicts the target inside the gap; the verification at fresh
    seeds must catch it (no setting within the +-1 deg margin exists), with its reason."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    data = surrogate_study(runner="test_surrogate:step_response")
    data["runner_options"] = {"noise_sd": 0.6}
    result = run_study(parse_study_config(data), tmp_path / "s", inline=True)
    truth = step_response(result.calibrated, 0, noise_sd=0.0)["angle_deg"]
    assert abs(truth - 32.62) > MARGIN  # by construction: the gap
    assert not result.verified
    assert result.verification["equivalence"]["decision"] in ("not equivalent", "undecided")
    with StudyStore(tmp_path / "s") as store:
        verdict = next(d for d in store.stage("verification")["decisions"] if d["what"] == "verified")
    assert verdict["value"] is False and "equivalence test (TOST)" in verdict["reason"]


def test_space_filling_over_all_factors(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    data = surrogate_study(strategy={"name": "surrogate", "inputs": "all", "initial_runs": 14, "max_runs": 60,
                                     "batch": 2})
    result = run_study(parse_study_config(data), tmp_path / "s", inline=True)
    with StudyStore(tmp_path / "s") as store:
        counts = store.counts()
        initial = store.stage("initial")
    assert "screening" not in counts and counts["initial"] == {"finished": 14}
    assert initial["design"] == "sobol" and len(result.significant) == 6
    assert abs(noise_free(result.calibrated) - 32.62) < MARGIN


# --- bad options: one error line each, before any run --------------------------------------------


BAD_OPTIONS = {
    "unknown strategy": ({"strategy": {"name": "bayes"}}, "strategy.name", "unknown strategy 'bayes'; use one of: paper, surrogate"),
    "unknown key": ({"strategy": {"name": "surrogate", "max_run": 50}}, "strategy.max_run",
                    "unknown key (did you mean max_runs?)"),
    "budget too small": ({"strategy": {"name": "surrogate", "max_runs": 15}}, "strategy.max_runs",
                         "cannot hold the initial design (12 runs)"),
    "bad literal": ({"strategy": {"name": "surrogate", "inputs": "some"}}, "strategy.inputs", "significant"),
    "probability": ({"strategy": {"name": "surrogate", "probability": 1.5}}, "strategy.probability", "lower it"),
    "prior outside": ({"strategy": {"name": "surrogate", "prior": {"tea_tea_static_friction": 1.3}}},
                      "strategy.prior.tea_tea_static_friction", "outside the factor's range"),
    "prior unknown": ({"strategy": {"name": "surrogate", "prior": {"tea_tea_friction": 0.9}}},
                      "strategy.prior.tea_tea_friction", "not a study factor"),
    "placement wider": ({"strategy": {"name": "surrogate", "margin_deg": 3.0}, "verification": {"margin_deg": 2.0}},
                        "strategy.margin_deg", "wider than the verification margin"),
    "paper section": ({"strategy": {"name": "surrogate"}, "steepest_ascent": {"steps": 5}}, "steepest_ascent",
                      "belongs to the paper strategy"),
    "paper key": ({"strategy": {"name": "paper", "max_runs": 60}}, "strategy.max_runs", "unknown key"),
    "length scales": ({"strategy": {"name": "surrogate", "length_scale_bounds": [2.0, 1.0]}}, "strategy",
                      "0 < low < high"),
    "verification max": ({"verification": {"runs": 10, "max_runs": 5}}, "verification", "below runs"),
    "placement weight": ({"strategy": {"name": "surrogate", "placement_weight": -1.0}}, "strategy.placement_weight",
                         "greater than or equal to 0"),
    "noise posterior": ({"strategy": {"name": "surrogate", "noise_posterior": "reml"}}, "strategy.noise_posterior",
                        "'corrected' or 'profile'"),
    "noise check": ({"strategy": {"name": "surrogate", "noise_check": 0.7}}, "strategy.noise_check",
                    "less than 0.5"),
}


@pytest.mark.parametrize("case", list(BAD_OPTIONS))
def test_bad_strategy_options_give_one_error_line_before_any_run(case, tmp_path, monkeypatch, capsys):
    change, field, text = BAD_OPTIONS[case]
    line = calibrate_error_line(study_dict(**change), tmp_path, monkeypatch, capsys)
    assert line.startswith(f"error: {field}") and text in line, line


# --- kill -9 mid-sequence, resume ------------------------------------------------------------------


def finished_runs(db) -> dict[str, tuple[float, float, str]]:
    if not db.exists():
        return {}
    try:
        with sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5) as conn:
            rows = conn.execute("SELECT run_id, started_at, finished_at, stage FROM runs WHERE status = 'finished'"
                                ).fetchall()
    except sqlite3.OperationalError:
        return {}
    return {r[0]: (r[1], r[2], r[3]) for r in rows}


@pytest.mark.timeout(240)
def test_sigkill_mid_sequence_then_resume_gives_the_same_calibrated_set(tmp_path, surrogate_run):
    uninterrupted, reference_stages, reference_runs, _ = surrogate_run
    # the same study (same seeds, batch 2) with simulated run time, two local workers
    config = write_toml(surrogate_study(runner_options={**NOISY, "sleep_s": 0.15}), tmp_path / "study.toml")
    study_dir = tmp_path / "study"
    command = [sys.executable, "-m", "demcal.cli", "calibrate", str(config), "--dir", str(study_dir),
               "--workers", "2", "--quiet"]
    db = study_dir / "study.sqlite"
    process = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.time() + 150
        # the 12 screening runs, then kill inside the surrogate's batches
        while sum(stage == "surrogate" for *_, stage in finished_runs(db).values()) < 3:
            assert process.poll() is None, process.stderr.read().decode()
            assert time.time() < deadline, "study did not progress"
            time.sleep(0.05)
        os.kill(process.pid, signal.SIGKILL)
        process.wait(timeout=30)
    finally:
        try:  # the pool's worker processes of the killed study (same session), by group id
            os.killpg(process.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    before = finished_runs(db)
    with StudyStore(study_dir) as store:
        assert store.meta("status") == "running" and store.meta("calibrated") is None
    rerun = subprocess.run(command, capture_output=True, text=True, timeout=200)
    assert rerun.returncode == 0, rerun.stderr
    with StudyStore(study_dir) as store:
        runs = store.runs()
        calibrated = store.meta("calibrated")
        stages = {s["name"]: s for s in store.stages()}
    after = {r.run_id: r for r in runs}
    for run_id, (started, finished, _) in before.items():  # no finished run was run again
        assert (after[run_id].started_at, after[run_id].finished_at) == (started, finished)
    assert all(r.status == "finished" and r.executions == 1 for r in runs)
    assert len({(r.stage, r.point, r.replicate) for r in runs}) == len(runs)
    # the same calibrated set, the same sequence of runs as the uninterrupted (inline) study
    assert calibrated == uninterrupted.calibrated
    assert sorted((r.stage, r.point, r.seed) for r in runs) == sorted((r.stage, r.point, r.seed) for r in reference_runs)
    assert [s["params"] for s in stages["surrogate"]["sequence"]] == \
        [s["params"] for s in reference_stages["surrogate"]["sequence"]]
    assert stages["verification"]["values_deg"] == reference_stages["verification"]["values_deg"]
    assert (study_dir / "report.html").is_file()


# --- a Dask cluster runs the batches ---------------------------------------------------------------


@pytest.mark.timeout(240)
def test_a_dask_local_cluster_runs_the_surrogate_batches(tmp_path, surrogate_run):
    distributed = pytest.importorskip("distributed")
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    uninterrupted, _, _, _ = surrogate_run
    cfg = parse_study_config(surrogate_study(runner_options={**NOISY, "sleep_s": 0.05}))
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                  silence_logs=50) as cluster, distributed.Client(cluster) as client:
        worker_pids = set(client.run(os.getpid).values())
        result = run_study(cfg, tmp_path / "s", dask=client)
    with StudyStore(tmp_path / "s") as store:
        runs = store.runs("surrogate")
    pids = {int(r.host.split(":")[1]) for r in runs}
    assert pids <= worker_pids and len(pids) == 2  # both workers ran the batches
    assert result.calibrated == uninterrupted.calibrated


def coded_levels(params: dict) -> dict:
    # c = 2 (x - mid) / (high - low)
    return {n: 2.0 * (params[n] - 0.5 * (lo + hi)) / (hi - lo) for n, lo, hi in TABLE2 if n in params}


def test_the_path_search_keeps_every_search_run_on_one_line_through_the_prior(tmp_path):
    import numpy as np

    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    data = surrogate_study(strategy={"name": "surrogate", "max_runs": 60, "batch": 2, "search": "path"})
    result = run_study(parse_study_config(data), tmp_path / "study", inline=True)
    with StudyStore(tmp_path / "study") as store:
        surrogate = {s["name"]: s for s in store.stages()}["surrogate"]
    path = next(d for d in surrogate["decisions"] if d["what"] == "search path")["value"]
    active = list(result.significant)
    assert set(path["direction"]) == set(active)
    # the direction follows the planted main effects (X2 2.0, X3 1.5, X5 1.0: all rising, X2 most)
    direction = np.array([path["direction"][n] for n in active])
    assert np.all(direction > 0) and path["direction"]["tea_tea_static_friction"] == pytest.approx(1.0)
    # the path runs corner to corner (the prior is the middle) and its ends bracket the target
    low, high = coded_levels(path["from"]), coded_levels(path["to"])
    assert all(low[n] == pytest.approx(-1.0) and high[n] == pytest.approx(1.0) for n in active)
    middles = {n: 0.5 * (lo + hi) for n, lo, hi in TABLE2}
    assert noise_free({**middles, **path["from"]}) < 32.62 < noise_free({**middles, **path["to"]})
    # every search run and the calibrated set lie on x(t) = clip(t d, -1, 1)
    line = np.clip(np.linspace(-3.0, 3.0, 60001)[:, None] * direction[None, :], -1.0, 1.0)
    settings = [s["coded"] for s in surrogate["sequence"]] + [coded_levels(result.calibrated)]
    for coded in settings:
        x = np.array([coded[n] for n in active])
        assert float(np.min(np.max(np.abs(line - x), axis=1))) < 1e-4
    assert abs(noise_free(result.calibrated) - 32.62) < MARGIN / 2
    assert result.verification["verified"]


def test_the_box_search_spreads_over_the_slice_and_still_calibrates(tmp_path):
    import numpy as np

    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    data = surrogate_study(strategy={"name": "surrogate", "max_runs": 60, "batch": 2, "search": "box"})
    result = run_study(parse_study_config(data), tmp_path / "study", inline=True)
    assert abs(noise_free(result.calibrated) - 32.62) < MARGIN / 2 and result.verification["verified"]
    with StudyStore(tmp_path / "study") as store:
        surrogate = {s["name"]: s for s in store.stages()}["surrogate"]
    assert "search path" not in [d["what"] for d in surrogate["decisions"]]
    # off one line: the run settings span more than one direction from the prior (the middle)
    active = list(result.significant)
    settings = np.array([[s["coded"][n] for n in active] for s in surrogate["sequence"]])
    assert len(active) >= 2 and np.linalg.matrix_rank(settings, tol=0.05) >= 2


def test_a_path_that_misses_the_target_is_left_for_the_box(tmp_path):
    """A saddle: the main effects point along the diagonal where X2 X3 lifts the angle (36 + 5 c^2
    along it: never the target), while the off-diagonal corners hold it (36 - 5 + ...). The path
    laid by the main effects cannot reach the target; the box can, and the search goes there."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    saddle = {"intercept": 36.0, "noise_sd": 0.5, "quadratic": {},
              "linear": {n: 0.0 for n, _, _ in TABLE2} | {"tea_tea_static_friction": 1.0, "tea_tea_rolling_friction": 1.0},
              "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 5.0}}
    searched = ["tea_tea_static_friction", "tea_tea_rolling_friction"]
    data = surrogate_study(runner_options=saddle, screening={"significant": searched},
                           strategy={"name": "surrogate", "max_runs": 60, "batch": 2, "search": "path"})
    result = run_study(parse_study_config(data), tmp_path / "study", inline=True)
    with StudyStore(tmp_path / "study") as store:
        surrogate = {s["name"]: s for s in store.stages()}["surrogate"]
    path_decisions = [d for d in surrogate["decisions"] if d["what"] == "search path"]
    assert [d["value"] for d in path_decisions][1:] == ["left for the box"]
    assert "no setting on the path is likely" in path_decisions[1]["reason"]
    # on the path (the diagonal) the angle never falls below 35.8 deg; the set found lies off it
    assert abs(noise_free(result.calibrated, saddle) - 32.62) < MARGIN / 2
    c = coded_levels(result.calibrated)
    assert c["tea_tea_static_friction"] * c["tea_tea_rolling_friction"] < -0.3
    assert result.verification["verified"]


def test_a_factor_the_slice_needs_joins_the_search(tmp_path):
    """The screening keeps the two largest effects (top_k = 2: X2, X3) and holds X5 at its middle,
    but on that slice the angle never falls below 33.5 deg (39 - 3 - 2.5 at the corner): the
    target 32.62 deg needs X5 towards its high level too. The search sees the slice cannot reach
    it and adds X5 (its screening effect points the way), then calibrates on the larger slice."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    needs_x5 = {"intercept": 39.0, "noise_sd": 0.5, "quadratic": {}, "interactions": {},
                "linear": {n: 0.0 for n, _, _ in TABLE2} | {"tea_tea_static_friction": -3.0,
                                                             "tea_tea_rolling_friction": -2.5,
                                                             "tea_pvc_static_friction": -1.5}}
    data = surrogate_study(runner_options=needs_x5, screening={"selection": "top_k", "top_k": 2})
    result = run_study(parse_study_config(data), tmp_path / "study", inline=True)
    with StudyStore(tmp_path / "study") as store:
        surrogate = {s["name"]: s for s in store.stages()}["surrogate"]
    assert list(result.significant) == ["tea_tea_static_friction", "tea_tea_rolling_friction",
                                        "tea_pvc_static_friction"]
    recruited = [d for d in surrogate["decisions"] if d["what"] == "recruited factor"]
    assert len(recruited) == 1 and list(recruited[0]["value"]) == ["tea_pvc_static_friction"]
    assert recruited[0]["value"]["tea_pvc_static_friction"] == 0.8  # its high level: towards the target
    assert "cannot reach" in recruited[0]["reason"]
    probes = [s for s in surrogate["sequence"] if s["kind"] == "probe"]
    assert len(probes) == 2 and all(s["params"]["tea_pvc_static_friction"] == 0.8 for s in probes)
    # without X5 the nearest the slice gets is 33.5 deg, 0.88 off; with it the set is on target
    assert abs(noise_free(result.calibrated, needs_x5) - 32.62) < MARGIN / 2
    assert coded_levels(result.calibrated)["tea_pvc_static_friction"] > 0.3
    assert result.verification["verified"]
    # the runs before it joined name it at its middle level, so the report maps them over every pair
    assert all(s["params"]["tea_pvc_static_friction"] == 0.7 for s in surrogate["sequence"][:probes[0]["point"] - 1])
    from demcal.report import build_report

    html = build_report(tmp_path / "study").read_text()
    assert "recruited factor" in html and html.count("gp-") >= 3
