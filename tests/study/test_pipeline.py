"""The whole pipeline on the analytic plug-in runner: stages, store, decisions, planted factors."""

from __future__ import annotations

import json
import sqlite3

import pytest

from demcal.study.runners import planted_response
from demcal.study.store import StudyStore

from study_helpers import PLANTED, study_dict


def noise_free_angle(params: dict) -> float:
    options = {**PLANTED, "noise_sd": 0.0}
    return planted_response(params, seed=0, out_dir=None, **options)["angle_deg"]


def test_planted_significant_factors_are_found(planted_study):
    cfg, result, directory = planted_study
    assert set(result.significant) == {"tea_tea_static_friction", "tea_tea_rolling_friction", "tea_pvc_static_friction"}
    with StudyStore(directory) as store:
        screening = store.stage("screening")
    # planted PB effects are 2 x the coded coefficients; interactions alias partly (1/3) into them
    by_name = {screening["analysis"]["label_to_name"][r["factor"]]: r for r in screening["analysis"]["rows"]}
    for name, coefficient in PLANTED["linear"].items():
        assert by_name[name]["effect"] == pytest.approx(2 * coefficient, abs=0.35), name
    # ranking by contribution follows the planted sizes for the three big ones
    ranking = [screening["analysis"]["label_to_name"][x] for x in screening["analysis"]["ranking"][:3]]
    assert ranking == ["tea_tea_static_friction", "tea_tea_rolling_friction", "tea_pvc_static_friction"]


def test_every_stage_table_is_in_the_store(planted_study):
    cfg, result, directory = planted_study
    with StudyStore(directory) as store:
        stages = {s["name"]: s for s in store.stages()}
        counts = store.counts()
        runs = store.runs()
    assert list(stages) == ["screening", "steepest_ascent", "box_behnken", "optimum", "verification"]
    assert counts["screening"] == {"finished": 12}
    assert counts["steepest_ascent"] == {"finished": 5}
    assert counts["box_behnken"] == {"finished": 17}
    assert counts["verification"] == {"finished": 5}
    assert len(stages["screening"]["runs"]) == 12 and all(r["angle_deg"] is not None for r in stages["screening"]["runs"])
    # steepest ascent: Table 7 shape -- 5 steps along positive effects from the low ends to the high ends
    ascent = stages["steepest_ascent"]
    steps = [r["params"] for r in ascent["runs"]]
    assert steps[0]["tea_tea_static_friction"] == pytest.approx(0.8)
    assert steps[-1]["tea_tea_static_friction"] == pytest.approx(1.0)
    assert steps[2]["tea_pvc_static_friction"] == pytest.approx(0.7)
    # non-significant factors at their middle level on every step
    assert all(p["tea_tea_restitution"] == pytest.approx(0.05) and p["tea_pvc_rolling_friction"] == pytest.approx(0.03)
               for p in steps)
    # Eq. 5 recomputed from the stored angles
    for row in ascent["runs"]:
        assert row["relative_error_pct"] == pytest.approx(abs(row["angle_deg"] - 32.62) / 32.62 * 100)
    best = min(ascent["runs"], key=lambda r: r["relative_error_pct"])["step"]
    assert ascent["best_step"] == best
    # Box-Behnken: steps n-1 and n+1 as low and high, 17 runs, 5 centre points
    box = stages["box_behnken"]
    centre = ascent["centre_step"]
    low_step = next(r["params"] for r in ascent["runs"] if r["step"] == centre - 1)
    high_step = next(r["params"] for r in ascent["runs"] if r["step"] == centre + 1)
    for name, f in box["factors"].items():
        assert f["low"] == pytest.approx(min(low_step[name], high_step[name]))
        assert f["high"] == pytest.approx(max(low_step[name], high_step[name]))
    assert len(box["runs"]) == 17
    assert sum(all(v == 0 for v in r["coded"].values()) for r in box["runs"]) == 5
    sources = [r["source"] for r in box["analysis"]["anova"]]
    assert {"Model", "Residual", "Lack of fit", "Pure error"} <= set(sources)
    # every run row is written with its metadata
    for r in runs:
        assert r.status == "finished" and r.executions == 1 and r.started_at <= r.finished_at
        assert r.engine_version.startswith("demcal") and r.host and len(r.param_hash) == 64
    # WAL mode
    with sqlite3.connect(directory / "study.sqlite") as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_calibrated_set_reproduces_the_target_on_the_true_surface(planted_study):
    cfg, result, directory = planted_study
    # the optimum lies inside the Box-Behnken box and the noise-free planted surface gives ~32.62 there
    with StudyStore(directory) as store:
        box = store.stage("box_behnken")
        optimum = store.stage("optimum")
    for name, value in optimum["actual"].items():
        assert box["factors"][name]["low"] - 1e-9 <= value <= box["factors"][name]["high"] + 1e-9
    assert optimum["predicted_deg"] == pytest.approx(32.62, abs=0.01)
    assert noise_free_angle(result.calibrated) == pytest.approx(32.62, abs=0.3)
    # verification: 5 runs at the calibrated set; the t-test agrees with scipy's one-sample test
    from scipy import stats

    values = result.verification["values_deg"]
    assert len(values) == 5
    assert result.verification["test"]["p"] == pytest.approx(stats.ttest_1samp(values, 32.62).pvalue)
    assert json.loads((directory / "result.json").read_text())["calibrated"] == result.calibrated


def test_decisions_are_recorded_with_reasons(planted_study):
    cfg, result, directory = planted_study
    with StudyStore(directory) as store:
        decisions = [d for s in store.stages() for d in s["decisions"]]
    whats = [d["what"] for d in decisions]
    for expected in ("significant factors", "steepest-ascent path", "non-significant factors",
                     "Box-Behnken centre step", "Box-Behnken levels", "optimum", "verified"):
        assert expected in whats
    assert all(d["reason"] for d in decisions)


def test_no_significant_factor_falls_back_to_top_k(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    flat = {"intercept": 32.6, "linear": {}, "noise_sd": 0.3}
    cfg = parse_study_config(study_dict(runner_options=flat, screening={"fallback_top_k": 3}))
    result = run_study(cfg, tmp_path / "s", inline=True, report=False)
    with StudyStore(tmp_path / "s") as store:
        decision = store.stage("screening")["decisions"][0]
    assert len(result.significant) == 3
    assert "no factor had p < 0.05" in decision["reason"] and "fell back" in decision["reason"]


def test_best_step_at_the_path_end_extends_the_path(tmp_path):
    """Target beyond the high end of the ranges: the study runs steps 6, 7 and records why."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    options = {**PLANTED, "intercept": 30.0, "noise_sd": 0.05,
               "ranges": {n: [lo, hi] for n, lo, hi in
                          [("tea_tea_restitution", 0.01, 0.09), ("tea_tea_static_friction", 0.8, 1.0),
                           ("tea_tea_rolling_friction", 0.01, 0.2), ("tea_pvc_restitution", 0.01, 0.2),
                           ("tea_pvc_static_friction", 0.6, 0.8), ("tea_pvc_rolling_friction", 0.01, 0.05)]}}
    # at coded +1 the angle is ~30 + 2.2 = 32.2 < 32.62: the least error is at step 5 (the end)
    cfg = parse_study_config(study_dict(runner_options=options, steepest_ascent={"max_extra_steps": 2}))
    run_study(cfg, tmp_path / "s", inline=True, report=False)
    with StudyStore(tmp_path / "s") as store:
        ascent = store.stage("steepest_ascent")
    steps = [r["step"] for r in ascent["runs"]]
    assert steps[:5] == [1, 2, 3, 4, 5] and 6 in steps
    extend = [d for d in ascent["decisions"] if d["what"] == "extend the path"]
    assert extend and "end of the path" in extend[0]["reason"]
    # the box centre is never the outermost step that was run (n-1 and n+1 must exist)
    assert min(steps) < ascent["centre_step"] < max(steps)


def test_a_runner_error_is_not_retried_and_stops_the_study_with_a_clear_message(tmp_path):
    from demcal.errors import DemcalError
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    # the first PB run sets tea_tea_restitution to its high level 0.09: make that design point fail
    options = {**PLANTED, "fail_when": {"tea_tea_restitution": 0.09}}
    cfg = parse_study_config(study_dict(runner_options=options, execution={"max_retries": 1}))
    with pytest.raises(DemcalError) as info:
        run_study(cfg, tmp_path / "s", inline=True, report=False)
    message = str(info.value)
    assert "stage.screening" in message and "failed" in message and "run the same command again" in message
    with StudyStore(tmp_path / "s") as store:
        runs = store.runs("screening")
    failed = [r for r in runs if r.status == "failed"]
    assert failed and all(r.attempts == 1 for r in failed)  # same parameters and seed: no retry
    assert all("planted failure" in r.error for r in failed)
    assert {r.status for r in runs} == {"finished", "failed"}


def test_on_failure_continue_fits_with_the_runs_it_has(tmp_path, planted_study):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    # Box-Behnken run 1 of the planted study: X2 and X3 at -1, X5 at 0 -- make it fail every time
    _, _, reference_dir = planted_study
    with StudyStore(reference_dir) as store:
        first = store.stage("box_behnken")["runs"][0]["params"]
    fail = {k: first[k] for k in ("tea_tea_static_friction", "tea_tea_rolling_friction", "tea_pvc_static_friction")}
    cfg = parse_study_config(study_dict(runner_options={**PLANTED, "fail_when": fail},
                                        execution={"on_failure": "continue", "max_retries": 0}))
    messages: list[str] = []
    result = run_study(cfg, tmp_path / "s", inline=True, report=False, log=messages.append)
    with StudyStore(tmp_path / "s") as store:
        box = store.stage("box_behnken")
        failed = [r for r in store.runs("box_behnken") if r.status == "failed"]
    assert len(failed) == 1 and failed[0].point == 1 and "planted failure" in failed[0].error
    used = next(d for d in box["decisions"] if d["what"] == "runs used in the fit")
    assert used["value"] == 16
    assert any("continuing without it" in m for m in messages)
    assert result.verification["values_deg"] and len(result.calibrated) == 6


def test_materials_from_a_demcal_lab_result(tmp_path):
    """`demcal lab properties ... --json` output as materials.tea.lab_result."""
    import subprocess
    import sys
    from pathlib import Path

    from demcal.lab.properties import properties_from_csv
    from demcal.study.config import parse_study_config
    from demcal.study.study import resolved_materials

    root = Path(__file__).resolve().parents[2]
    sheets = [root / "examples" / "lab-density.csv", root / "examples" / "lab-compression.csv"]
    out = subprocess.run([sys.executable, "-m", "demcal.cli", "lab", "properties", *map(str, sheets), "--json"],
                         capture_output=True, text=True, check=True).stdout
    (tmp_path / "lab.json").write_text(out)
    data = study_dict()
    data["materials"]["tea"] = {"lab_result": "lab.json"}
    cfg = parse_study_config(data, base_dir=tmp_path)
    tea = resolved_materials(cfg)["tea"]
    props = properties_from_csv(sheets)
    assert tea == {"density_kg_m3": props.density.mean, "shear_modulus_pa": props.shear_modulus.mean,
                   "poisson_ratio": props.poisson_ratio.mean}


def test_failed_runs_that_leave_the_quadratic_inestimable_fall_back_to_a_smaller_model(tmp_path, planted_study):
    """The four Box-Behnken runs with X2 and X3 both at +-1 fail: X2*X3 is never seen, so neither
    the quadratic nor the 2FI model is estimable; the study fits the linear model and records
    why, instead of stopping on an aliasing error."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    _, _, reference_dir = planted_study
    with StudyStore(reference_dir) as store:
        box = store.stage("box_behnken")
    x2, x3, x5 = (box["factors"][n] for n in ("tea_tea_static_friction", "tea_tea_rolling_friction",
                                              "tea_pvc_static_friction"))
    # X5 at its centre: the ascent steps n-1 and n+1 (all three low or all high) do not match
    corners = [{"tea_tea_static_friction": a, "tea_tea_rolling_friction": b, "tea_pvc_static_friction": x5["centre"]}
               for a in (x2["low"], x2["high"]) for b in (x3["low"], x3["high"])]
    cfg = parse_study_config(study_dict(runner_options={**PLANTED, "fail_when": corners},
                                        execution={"on_failure": "continue", "max_retries": 0}))
    messages: list[str] = []
    result = run_study(cfg, tmp_path / "s", inline=True, report=False, log=messages.append)
    with StudyStore(tmp_path / "s") as store:
        box = store.stage("box_behnken")
        failed = [r for r in store.runs() if r.status == "failed"]
    assert len(failed) == 4 and {r.stage for r in failed} == {"box_behnken"}
    model = next(d for d in box["decisions"] if d["what"] == "model")
    assert model["value"] == "linear" and "inestimable" in model["reason"] and "4 failed" in model["reason"]
    assert box["analysis"]["model"] == "linear"
    assert any("fitted the linear model instead" in m for m in messages)
    assert len(result.calibrated) == 6


def test_one_significant_factor_is_topped_up_to_min_significant_and_the_study_finishes(tmp_path):
    """Only X3 matters (the coarse quick model's case): screening finds it alone, the next largest
    contribution is added (min_significant = 2, reason recorded) and a face-centred CCD follows;
    with min_significant = 3 the paper's Box-Behnken design follows instead."""
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    planted = {**PLANTED, "linear": {"tea_tea_rolling_friction": 6.0},
               "interactions": {}, "quadratic": {}, "noise_sd": 0.5, "intercept": 40.0}
    for minimum, design, n_box in ((2, "central_composite_face", 13), (3, "box_behnken", 17)):
        cfg = parse_study_config(study_dict(runner_options=planted, screening={"min_significant": minimum}))
        result = run_study(cfg, tmp_path / f"s{minimum}", inline=True, report=False)
        with StudyStore(tmp_path / f"s{minimum}") as store:
            screening = store.stage("screening")
            box = store.stage("box_behnken")
            counts = store.counts()
        decision = next(d for d in screening["decisions"] if d["what"] == "significant factors")
        assert "tea_tea_rolling_friction (p = " in decision["reason"]
        assert f"min_significant = {minimum}" in decision["reason"]
        assert len(result.significant) == minimum and "tea_tea_rolling_friction" in result.significant
        assert box["design"] == design and counts["box_behnken"] == {"finished": n_box}
        assert result.verification["values_deg"] and len(result.calibrated) == 6
