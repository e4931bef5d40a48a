"""After a verification that fails, the surrogate names a better set from every run, the
verification's included: the calibrated set it reports (not verified), with the tested set and its
verdict kept (`Strategy.revise`)."""

from __future__ import annotations

import copy
import json
import math

import pytest

from demcal.study.runners import planted_response
from demcal.study.store import StudyStore
from study_helpers import PLANTED, run_demcal, study_dict, write_toml

# the planted noisy surface of test_surrogate.py at seed sd 1.5, and a margin of 0.6 deg that no
# TOST of the runs the budget leaves can pass at that sd (it needs the mean within
# 0.6 - t * 1.5 / sqrt(n) of the target, below zero for n < 18): every verification fails, so
# every study's set is revised unless the model still prefers the tested one
NOISY = {**copy.deepcopy(PLANTED), "intercept": 32.0, "noise_sd": 1.5,
         "linear": {**PLANTED["linear"], "tea_tea_static_friction": 2.0, "tea_tea_rolling_friction": 1.5,
                    "tea_pvc_static_friction": 1.0},
         "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 0.6}}
TARGET = 32.62


def noise_free(params: dict) -> float:
    return planted_response(params, 0, None, **{**NOISY, "noise_sd": 0.0})["angle_deg"]


def failing_study(seed: int) -> dict:
    return study_dict(runner_options=copy.deepcopy(NOISY), strategy={"name": "surrogate", "max_runs": 30, "batch": 2},
                      verification={"margin_deg": 0.6}, study={"name": "revise", "seed": seed})


@pytest.fixture(scope="module")
def failed_studies(tmp_path_factory):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    out = []
    for seed in (1, 2, 3):
        directory = tmp_path_factory.mktemp(f"revise{seed}") / "study"
        out.append((seed, directory, run_study(parse_study_config(failing_study(seed)), directory, inline=True)))
    return out


def test_a_revised_set_is_closer_to_the_target_than_the_tested_one(failed_studies):
    revised = [r for _, _, r in failed_studies if r.to_dict()["revised"]]
    assert all(not r.verified for _, _, r in failed_studies)
    assert len(revised) >= 2
    for result in revised:
        tested = result.verification["params"]
        assert result.calibrated != tested
        # the set the study reports is nearer the target than the one the verification measured off
        assert abs(noise_free(result.calibrated) - TARGET) < abs(noise_free(tested) - TARGET)
        u = result.calibration.uncertainty
        assert u["revised"] and u["tested_params"] == tested
        # the model has absorbed the verification runs: at the tested set it predicts their mean
        # within two of its standard errors
        values = result.verification["values_deg"]
        mean = sum(values) / len(values)
        assert abs(u["tested_predicted_deg"] - mean) < 2 * 1.5 / math.sqrt(len(values))
        # the revised set's own posterior is what the report quotes; it is not verified
        assert abs(u["predicted_deg"] - TARGET) < abs(u["tested_predicted_deg"] - TARGET)


def test_the_revision_is_recorded_and_reported_not_verified(failed_studies):
    from demcal.report import build_report

    seed, directory, result = next((s, d, r) for s, d, r in failed_studies if r.to_dict()["revised"])
    with StudyStore(directory) as store:
        surrogate, verification = store.stage("surrogate"), store.stage("verification")
        calibrated = store.meta("calibrated")
    decision = next(d for d in surrogate["decisions"] if d["what"] == "revised set")
    assert "NOT verified" in decision["reason"] and "fresh-seed runs" in decision["reason"]
    assert surrogate["result"]["params"] == result.calibrated == calibrated
    assert verification["params"] == result.verification["params"] != calibrated  # the verdict is the tested set's
    saved = json.loads((directory / "result.json").read_text())
    assert saved["revised"] is True and saved["verification"]["verified"] is False
    html = build_report(directory).read_text()
    assert "Revised after the verification, not verified" in html and "The tested set" in html
    export = (directory / "calibrated.toml").read_text()
    assert "NOT verified" in export


def test_a_resumed_study_revises_to_the_same_set_without_a_new_run(failed_studies):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    seed, directory, result = next((s, d, r) for s, d, r in failed_studies if r.to_dict()["revised"])
    with StudyStore(directory) as store:
        before = len(store.runs())
    again = run_study(parse_study_config(failing_study(seed)), directory, inline=True)
    with StudyStore(directory) as store:
        assert len(store.runs()) == before
    assert again.calibrated == result.calibrated and again.verification["params"] == result.verification["params"]


def test_a_verified_set_is_never_revised(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    quiet = {**NOISY, "noise_sd": 0.6}
    data = study_dict(runner_options=quiet, strategy={"name": "surrogate", "max_runs": 60, "batch": 2},
                      verification={"margin_deg": 1.0}, study={"name": "surrogate", "seed": 5})
    result = run_study(parse_study_config(data), tmp_path / "s", inline=True)
    assert result.verified and not result.to_dict()["revised"]
    assert result.calibrated == result.verification["params"]


def test_demcal_calibrate_prints_the_revised_and_the_tested_set(failed_studies, tmp_path, capsys):
    seed, directory, result = next((s, d, r) for s, d, r in failed_studies if r.to_dict()["revised"])
    path = write_toml(failing_study(seed), tmp_path / "revise.toml")
    code, out, err = run_demcal(capsys, "calibrate", str(path), "--dir", str(directory), "--quiet")
    assert code == 0, err
    assert "revised after the verification, NOT verified" in out and "tested set: " in out
    assert "verification of the tested set: " in out and "NOT verified" in out
