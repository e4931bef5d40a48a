"""The strategy seam: the core's typed evaluate(), the paper strategy's surface-adequacy decision,
the verification (both tests, sequential equivalence, sd 0), the study without the report."""

from __future__ import annotations

import subprocess
import sys

import pytest

from demcal.study.store import StudyStore
from study_helpers import PLANTED, study_dict


def test_evaluate_returns_typed_results_and_reuses_finished_runs(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.core import StudyCore
    from demcal.study.executors import InlineExecutor
    from demcal.study.records import DesignPoint, PointResult

    cfg = parse_study_config(study_dict())
    core = StudyCore(cfg, tmp_path / "s", InlineExecutor())
    points = [DesignPoint(1, cfg.middle_levels(), replicates=2), DesignPoint(2, {**cfg.middle_levels(),
                                                                                 "tea_tea_static_friction": 0.9})]
    first = core.evaluate("probe", points)
    assert all(isinstance(p, PointResult) for p in first)
    assert [len(p.runs) for p in first] == [2, 1] and all(p.finished for p in first)
    assert first[0].runs[0].seed != first[0].runs[1].seed and first[0].mean == pytest.approx(sum(first[0].angles) / 2)
    again = core.evaluate("probe", points)  # nothing new runs: the store has them
    assert [p.angles for p in again] == [p.angles for p in first]
    assert all(r.executions == 1 for r in core.store.runs("probe"))
    core.store.close()


def test_the_study_does_not_import_the_report():
    code = ("import sys; sys.path.insert(0, 'tests/study'); import tempfile\n"
            "from study_helpers import study_dict\n"
            "from demcal.study import parse_study_config, run_study\n"
            "run_study(parse_study_config(study_dict()), tempfile.mkdtemp() + '/s', inline=True)\n"
            "assert 'demcal.report' not in sys.modules, 'the study imported the report'\n")
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    run = subprocess.run([sys.executable, "-c", code], cwd=root, capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]


def test_run_study_refuses_to_build_the_report(tmp_path):
    from demcal.study import parse_study_config, run_study

    with pytest.raises(TypeError, match="build_report"):
        run_study(parse_study_config(study_dict()), tmp_path / "s", inline=True, report=True)
    assert not (tmp_path / "s").exists()


def test_paper_strategy_records_an_adequate_surface(planted_study):
    _, _, directory = planted_study
    with StudyStore(directory) as store:
        box = store.stage("box_behnken")
    adequacy = next(d for d in box["decisions"] if d["what"] == "surface adequacy")
    assert adequacy["value"]["adequate"] is True and adequacy["value"]["model_p"] < 0.05
    assert "the paper's conditions for using it" in adequacy["reason"]


def test_paper_strategy_flags_a_surface_of_noise_and_says_what_would_help(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    noise = {"intercept": 32.6, "linear": {"tea_tea_static_friction": 0.6}, "noise_sd": 2.0}
    cfg = parse_study_config(study_dict(runner_options=noise, screening={"selection": "top_k", "top_k": 3}))
    messages: list[str] = []
    run_study(cfg, tmp_path / "s", inline=True, log=messages.append)
    with StudyStore(tmp_path / "s") as store:
        adequacy = next(d for d in store.stage("box_behnken")["decisions"] if d["what"] == "surface adequacy")
    assert adequacy["value"]["adequate"] is False and adequacy["value"]["model_p"] >= 0.05
    reason = adequacy["reason"]
    assert reason.startswith("WARNING: the quadratic model is not significant (p = ")
    assert "What would help" in reason and "replicates_per_point" in reason and "surrogate" in reason
    assert "seed sd is" in reason  # from the centre points' pure error
    assert any("WARNING" in m for m in messages)


def test_paper_strategy_keeps_the_t_test_and_reports_the_equivalence_beside_it(planted_study):
    _, result, directory = planted_study
    v = result.verification
    assert v["decided_by"] == "t-test" and v["verified"] == (v["test"]["p"] > 0.05)
    assert v["equivalence"]["n"] == 5 and v["margin_deg"] == 1.0  # the default margin without replicates
    with StudyStore(directory) as store:
        verified = next(d for d in store.stage("verification")["decisions"] if d["what"] == "verified")
        margin = next(d for d in store.stage("verification")["decisions"] if d["what"] == "equivalence margin")
    assert "one-sample t-test" in verified["reason"] and "equivalence test is reported beside it" in verified["reason"]
    assert "default 1.0 deg" in margin["reason"]


def test_equivalence_verification_adds_runs_while_undecided(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    noisy = {**PLANTED, "noise_sd": 1.0}
    cfg = parse_study_config(study_dict(runner_options=noisy, verification={
        "test": "equivalence", "margin_deg": 1.5, "runs": 5, "max_runs": 40}))
    result = run_study(cfg, tmp_path / "s", inline=True)
    with StudyStore(tmp_path / "s") as store:
        stage = store.stage("verification")
        runs = store.runs()
    looks = stage["looks"]
    assert looks[0]["n"] == 5 and looks[0]["decision"] == "undecided"  # 5 runs at sd 1 cannot decide +-1.5
    assert len(looks) >= 2 and looks[-1]["decision"] != "undecided" or looks[-1]["n"] == 40
    assert any(d["what"] == "more verification runs" for d in stage["decisions"])
    n = len(stage["values_deg"])
    assert 5 < n <= 40 and result.verification["n"] == n
    ver = {r.seed for r in runs if r.stage == "verification"}
    assert len(ver) == n and not ver & {r.seed for r in runs if r.stage != "verification"}


def test_the_margin_follows_the_physical_replicates():
    from demcal.study.config import parse_study_config

    cfg = parse_study_config(study_dict(target={"angle_deg": 32.62, "replicates_deg": [31.9, 33.4, 32.1, 33.0, 32.7]}))
    # their sd: deviations -0.72 0.78 -0.52 0.38 0.08 from 32.62, sum of squares 1.548, sd sqrt(1.548 / 4) = 0.622
    assert cfg.margin_deg == pytest.approx(0.622, abs=0.0005)
    assert "physical replicates" in cfg.margin_source()
    assert parse_study_config(study_dict(verification={"margin_deg": 2.0})).margin_deg == 2.0


def test_identical_verification_values_are_a_clear_decision_not_a_p_of_zero(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    exact = {**PLANTED, "noise_sd": 0.0}  # a runner that ignores its seed
    cfg = parse_study_config(study_dict(runner_options=exact))
    result = run_study(cfg, tmp_path / "s", inline=True)
    with StudyStore(tmp_path / "s") as store:
        decisions = store.stage("verification")["decisions"]
    spread = next(d for d in decisions if d["what"] == "verification spread")
    assert "identical" in spread["reason"] and "seed" in spread["reason"]
    verified = next(d for d in decisions if d["what"] == "verified")
    assert verified["reason"].startswith("not verified: all 5 verification values are identical")
    assert result.verified is False


def test_the_strategy_can_plan_the_first_look_and_the_looks(tmp_path):
    # a strategy that measured the seed noise may put the first look where a TOST has power, or ask
    # for one look at every run it leaves; the plan (looks and their error spending) follows, and a
    # first look below verification.runs is ignored
    from demcal.doe.sequential import SequentialPlan
    from demcal.study.config import parse_study_config
    from demcal.study.core import StudyCore
    from demcal.study.executors import InlineExecutor
    from demcal.study.records import Calibration, VerificationDesign
    from demcal.study.verification import run_verification

    noisy = {**PLANTED, "noise_sd": 1.0}
    cfg = parse_study_config(study_dict(runner_options=noisy, verification={
        "test": "equivalence", "margin_deg": 1.5, "runs": 5, "max_runs": 40}))
    calibration = Calibration(params=cfg.middle_levels(), calibrated=(), predicted_deg=None)
    cases = [(VerificationDesign(12, 4, "sized"), 12, 4), (VerificationDesign(3, 4, "small"), 5, 4), (None, 5, 4),
             (VerificationDesign(12, 1, "one look"), 30, 1)]
    # verification.looks = 1 in the config (a fixed-size TOST): the strategy may size that one look,
    # never turn it into a look at every run left
    fixed = parse_study_config(study_dict(runner_options=noisy, verification={
        "test": "equivalence", "margin_deg": 1.5, "runs": 5, "max_runs": 40, "looks": 1}))
    cases += [(VerificationDesign(12, 1, "one look"), 12, 1, fixed), (None, 5, 1, fixed)]
    for i, (design, first, looks, *config) in enumerate(cases):
        core = StudyCore(config[0] if config else cfg, tmp_path / f"s{i}", InlineExecutor())
        record = run_verification(core, calibration, design=design, budget=30)
        stage = core.store.stage("verification")
        core.store.close()
        assert stage["looks"][0]["n"] == first
        plan = SequentialPlan.make(first, 30, looks, 0.05)
        assert stage["looks"][0]["nominal_alpha"] == pytest.approx(plan.nominal_alpha)
        assert (looks == 1) == (len(stage["looks"]) == 1 and plan.nominal_alpha == 0.05)
        named = {d["what"]: d["value"] for d in stage["decisions"]}
        asked_one_look = design is not None and design.looks == 1 and not config
        assert named.get("first look") == (12 if first == 12 else None)
        assert named.get("looks") == (1 if asked_one_look else None)
        assert first <= len(record.values_deg) <= 30
