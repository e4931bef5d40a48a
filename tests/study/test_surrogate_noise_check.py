"""The verification's first runs check the seed noise the search measured: where they spread too
widely for it, they go back to the search as replicates of the tested set, untested, and the set
the search then finds is verified at seeds after them (`NoiseCheck`, `Strategy.search_again`)."""

from __future__ import annotations

import copy
import math
import sqlite3

import pytest

from demcal.study.records import NoiseCheck
from demcal.study.store import StudyStore
from demcal.study.verification import noise_check_figures
from study_helpers import PLANTED, run_demcal, study_dict, write_toml

# the planted surface at seed sd 1.5 (test_surrogate_revise.py), and a seed sd "measured beforehand"
# of 0.2 deg with 2000 degrees of freedom: a measurement of another, quieter preset. The search
# trusts it too far and is sure of its set too soon; the verification's spread says otherwise.
NOISY = {**copy.deepcopy(PLANTED), "intercept": 32.0, "noise_sd": 1.5,
         "linear": {**PLANTED["linear"], "tea_tea_static_friction": 2.0, "tea_tea_rolling_friction": 1.5,
                    "tea_pvc_static_friction": 1.0},
         "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 0.6}}
MAX_RUNS = 50


def checked_study(seed: int, **strategy) -> dict:
    return study_dict(runner_options=copy.deepcopy(NOISY),
                      strategy={"name": "surrogate", "max_runs": MAX_RUNS, "batch": 2, "seed_sd_deg": 0.2,
                                "seed_sd_df": 2000, **strategy},
                      verification={"margin_deg": 1.5}, study={"name": "noise-check", "seed": seed})


def run(data: dict, directory):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    return run_study(parse_study_config(data), directory, inline=True)


@pytest.fixture(scope="module")
def studies(tmp_path_factory):
    out = {}
    for seed in (1, 2, 3):
        directory = tmp_path_factory.mktemp(f"check{seed}") / "study"
        out[seed] = (directory, run(checked_study(seed), directory))
    return out


def returned(result) -> bool:
    return any(d.what == "search again" for d in result.calibration.decisions)


def test_the_check_is_the_chi2_tail_of_the_runs_variance_averaged_over_the_strategys_sds():
    # n = 2: P(chi2_1 >= x) = erfc(sqrt(x / 2)); values 0, 2: s^2 = 2, at sd 1: x = 2
    one = noise_check_figures([0.0, 2.0], NoiseCheck(runs=2, noise_sd_deg=(1.0,), level=0.05, reason=""))
    assert one["p"] == pytest.approx(math.erfc(1.0), rel=1e-12) and not one["returned"]
    # n = 3: P(chi2_2 >= x) = exp(-x / 2); values 0, 1, 2: s^2 = 1; at sd 0.5 x = 8, at sd 1 x = 2
    two = noise_check_figures([0.0, 1.0, 2.0], NoiseCheck(runs=3, noise_sd_deg=(0.5, 1.0), level=0.2, reason=""))
    assert two["p"] == pytest.approx((math.exp(-4.0) + math.exp(-1.0)) / 2, rel=1e-12)
    assert two["sd_deg"] == pytest.approx(1.0) and two["mean_deg"] == pytest.approx(1.0)
    assert noise_check_figures([0.0, 1.0, 2.0], NoiseCheck(3, (0.5,), 0.05, ""))["returned"]  # exp(-4) = 0.018


def test_a_verification_too_noisy_for_the_search_goes_back_to_it(studies):
    back = {seed: (d, r) for seed, (d, r) in studies.items() if returned(r)}
    assert back, "no study's noise check sent its runs back (the search trusts a seed sd of 0.2 deg; runs spread 1.5)"
    for seed, (directory, result) in back.items():
        with StudyStore(directory) as store:
            runs = store.runs()
            surrogate = store.stage("surrogate")
        check = next(r for r in surrogate["sequence"] if r["kind"] == "noise check")
        first = [r for r in runs if r.stage == "verification" and r.point <= len(check["angles_deg"])]
        # the check's runs are the first verification runs, at the set the search had stopped at
        assert sorted(check["angles_deg"]) == sorted(r.result["angle_deg"] for r in first)
        assert sorted(check["seeds"]) == sorted(r.seed for r in first)
        assert all(r.params == first[0].params for r in first)
        # ... and a search batch followed them before the study stopped again
        after = surrogate["sequence"][surrogate["sequence"].index(check) + 1:]
        assert after and all(r["kind"] != "noise check" for r in after)
        # the verification that decides is a later one: its runs at seeds never used elsewhere
        final = [r for r in runs if r.stage == "verification" and r.point > len(first)]
        assert sorted(r.result["angle_deg"] for r in final) == sorted(result.verification["values_deg"])
        others = {r.seed for r in runs if r not in final}
        assert final and not others & {r.seed for r in final}
        # the check's decision, with its figures, heads the final verification's decisions
        record = result.verification_record
        assert record.decisions[0].what == "noise check" and "posterior predictive p" in record.decisions[0].reason
        assert not result.calibration.uncertainty.get("revised") or not result.verified
        # every run is counted against the budget, the check's included
        assert len(runs) <= MAX_RUNS
        assert result.to_dict()["runs_used"] == len(runs)


def test_a_check_that_passes_changes_nothing(studies, tmp_path):
    passed = [(seed, r) for seed, (_, r) in studies.items() if not returned(r)]
    assert passed, "every study was sent back"
    seed, result = passed[0]
    assert result.verification["noise_check"]["p"] >= 0.05
    plain = run(checked_study(seed, noise_check=0.0), tmp_path / "plain")
    assert "noise_check" not in plain.verification
    assert plain.calibrated == result.calibrated
    assert plain.verification["values_deg"] == result.verification["values_deg"]
    assert plain.verified == result.verified


def test_a_study_killed_after_its_noise_check_resumes_to_the_same_result(studies, tmp_path):
    import shutil

    seed, (directory, result) = next((s, v) for s, v in studies.items() if returned(v[1]))
    copy_dir = tmp_path / "study"
    shutil.copytree(directory, copy_dir)
    with StudyStore(copy_dir) as store:
        surrogate = store.stage("surrogate")
        reference = sorted((r.stage, r.point, r.seed, r.result["angle_deg"]) for r in store.runs())
    check = next(r for r in surrogate["sequence"] if r["kind"] == "noise check")
    later = [r["point"] for r in surrogate["sequence"][surrogate["sequence"].index(check) + 1:]]
    # the store as a kill right after the check's runs leaves it: the search batches after them
    # and the final verification not run
    with sqlite3.connect(copy_dir / "study.sqlite") as conn:
        conn.execute(f"DELETE FROM runs WHERE stage = 'surrogate' AND point IN ({','.join('?' * len(later))})", later)
        conn.execute("DELETE FROM runs WHERE stage = 'verification' AND point > ?", (len(check["angles_deg"]),))
    with StudyStore(copy_dir) as store:
        kept = {r.run_id: (r.started_at, r.finished_at) for r in store.runs()}
    resumed = run(checked_study(seed), copy_dir)
    with StudyStore(copy_dir) as store:
        runs = store.runs()
    assert sorted((r.stage, r.point, r.seed, r.result["angle_deg"]) for r in runs) == reference
    assert all((r.started_at, r.finished_at) == kept[r.run_id] for r in runs if r.run_id in kept)
    assert resumed.calibrated == result.calibrated and resumed.verified == result.verified
    assert resumed.verification["values_deg"] == result.verification["values_deg"]


def test_the_report_shows_the_check(studies):
    from demcal.report import build_report

    directory, _ = next(v for v in studies.values() if returned(v[1]))
    html = build_report(directory).read_text()
    assert "noise check" in html and "posterior predictive p" in html


def test_calibrate_says_the_runs_went_back(studies, tmp_path, capsys):
    import shutil

    seed, (directory, result) = next((s, v) for s, v in studies.items() if returned(v[1]))
    copy_dir = tmp_path / "study"
    shutil.copytree(directory, copy_dir)
    config = write_toml(checked_study(seed), tmp_path / "study.toml")
    code, out, err = run_demcal(capsys, "calibrate", str(config), "--dir", str(copy_dir), "--quiet")
    assert code == 0, err
    assert "noise check: the first" in out and "went back to the search" in out
