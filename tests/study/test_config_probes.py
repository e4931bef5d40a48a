"""Inputs found by probing the study config and runner contract (24 Dec): each was a traceback-free
but wrong outcome -- accepted as another value, or an error only after runs -- and is now one error
line naming the field before any run, or a failed run that names the runner. Valid but unusual
inputs next to them still pass."""

from __future__ import annotations

import sys

import numpy as np
import pytest

from demcal.errors import DemcalError
from demcal.study.config import parse_study_config
from demcal.study.runners import RunTask, _execute
from study_helpers import calibrate_error_line, run_cli, study_dict, write_toml

REPLICATES = [32.1, 32.9, 32.5, 33.0, 32.6]  # mean 32.62


def two_arguments(params, seed):  # a runner without the out_dir argument the study passes
    return {"angle_deg": 30.0}


def returns(value):
    def runner(params, seed, out_dir):
        return {"angle_deg": value}
    return runner


# runners returning each kind of bad angle, importable as "test_config_probes:NAME"
angle_minus_400 = returns(-400.0)
angle_1e300 = returns(1e300)
angle_text = returns("thirty")
angle_list = returns([30.0])
angle_true = returns(True)
angle_numpy = returns(np.float64(31.5))
angle_numpy_0d = returns(np.array(31.5))
angle_int = returns(31)


BAD = {
    # strict TOML types: these were read as seed 1 / 32.62 / a study without the strategy table
    "seed true": (study_dict(study={"name": "planted", "seed": True}), "study.seed", "whole number"),
    "angle as text": (study_dict(target={"angle_deg": "32.62"}), "target.angle_deg", "without quotes"),
    "runs 12.5": (study_dict(screening={"runs": 12.5}), "screening.runs", "whole number"),
    "strategy as a string": (study_dict(strategy="surrogate"), "strategy", "write a table"),
    # one replicate: the whole chain ran, then the verification's t-test failed
    "one replicate": (study_dict(target={"replicates_deg": [32.0]}), "target", "at least 2"),
    # angle_deg far from its replicates: the study aimed at 45 while the t-test compared with 32.62
    "angle outside its replicates": (study_dict(target={"angle_deg": 45.0, "replicates_deg": REPLICATES}),
                                     "target", "outside its replicates_deg"),
    # chosen_step beyond the path: refused only after the screening and the ascent had run
    "chosen step beyond the path": (study_dict(steepest_ascent={"chosen_step": 99}), "steepest_ascent",
                                    "beyond the path's 5 steps"),
    # a misspelt runner option: every run failed with a TypeError
    "misspelt runner option": (study_dict(runner_options={"noise": 0.1}), "runner_options.noise",
                               "takes no option 'noise'"),
    # a misspelt key says which it may have meant: in the study's tables, and in the rig's
    "misspelt study key": (study_dict(study={"name": "planted", "sed": 3}), "study.sed",
                           "unknown key (did you mean seed?)"),
    "misspelt verification key": (study_dict(verification={"margn_deg": 2.0}), "verification.margn_deg",
                                  "(did you mean margin_deg?)"),
    # an option of the wrong type: every run failed (or computed with text)
    "runner option as text": (study_dict(runner_options={"noise_sd": "0.2"}), "runner_options.noise_sd",
                              "without quotes (noise_sd = 0.2)"),
    "runner option not a number": (study_dict(runner_options={"noise_sd": "small"}), "runner_options.noise_sd",
                                   "takes noise_sd: float, got 'small'"),
    "runner option a number for a table": (study_dict(runner_options={"linear": 1.5}), "runner_options.linear",
                                           "takes linear: "),
    "runner without out_dir": (study_dict(runner="test_config_probes:two_arguments", runner_options={}),
                               "runner", "cannot be called as runner(params, seed, out_dir"),
    # top_k beyond the factors: silently all six
    "top_k beyond the factors": (study_dict(screening={"selection": "top_k", "top_k": 7}), "screening.top_k",
                                 "more than the 6 factors"),
    # a name with a '/' made the default folder study-a/b, two levels deep (or failed to make it)
    "study name with a slash": (study_dict(study={"name": "tea/quick"}), "study.name", "cannot name a folder"),
    "study name '..'": (study_dict(study={"name": ".."}), "study.name", "cannot name a folder"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_probed_config_is_one_error_line_before_any_run(case, tmp_path, monkeypatch, capsys):
    data, field, text = BAD[case]
    line = calibrate_error_line(data, tmp_path, monkeypatch, capsys)
    assert line.startswith(f"error: {field}") and text in line, line
    assert "rerun with --debug" not in line  # a named check, not the top-level fallback


@pytest.mark.parametrize("changes", [
    {"target": {"angle_deg": 32}},  # an integer where a float is asked
    {"factors": [{"name": "tea_tea_static_friction", "low": 0, "high": 1},
                 {"name": "tea_pvc_static_friction", "low": 0.5, "high": 1}]},
    {"target": {"angle_deg": 32.1, "replicates_deg": REPLICATES}},  # at an end of the replicates' range
    {"target": {"replicates_deg": [32.0, 33.0]}},
    {"box_behnken": {"levels": {"tea_tea_static_friction": [0.85, 0.95]}}},  # an array, as TOML gives it
    {"steepest_ascent": {"chosen_step": 5}},
    {"screening": {"selection": "top_k", "top_k": 6}},
    {"runner_options": {"noise_sd": 0.2, "intercept": 30}},  # an integer for a float
    {"runner_options": {"noise_sd": 0, "ranges": {"tea_tea_static_friction": [0.8, 1]}}},
    {"study": {"name": "tea quick 2026-12 (v2)"}},
])
def test_valid_unusual_configs_still_pass(changes):
    cfg = parse_study_config(study_dict(**changes))
    # the stored config (JSON) reads back as the same config (the report and rebuild read it)
    assert parse_study_config(cfg.to_toml_dict()).to_toml_dict() == cfg.to_toml_dict()


def test_levels_read_back_as_pairs():
    cfg = parse_study_config(study_dict(box_behnken={"levels": {"tea_tea_static_friction": [0.85, 0.95]}}))
    assert cfg.box_behnken.levels == {"tea_tea_static_friction": (0.85, 0.95)}
    with pytest.raises(DemcalError, match="box_behnken.levels"):
        parse_study_config(study_dict(box_behnken={"levels": {"tea_tea_static_friction": ["0.85", 0.95]}}))


def _task(runner: str, tmp_path) -> RunTask:
    return RunTask(run_id="x", stage="screening", point=1, replicate=0, params={"a": 1.0}, seed=1,
                   out_dir=str(tmp_path), runner=f"test_config_probes:{runner}")


@pytest.mark.parametrize("runner, words", [
    ("angle_minus_400", "angle_deg = -400, not an angle in degrees"),
    ("angle_1e300", "angle_deg = 1e+300, not an angle in degrees"),
    ("angle_text", "angle_deg = 'thirty' (str)"),
    ("angle_list", "angle_deg = [30.0] (list)"),
    ("angle_true", "angle_deg = True (bool)"),
])
def test_a_runner_angle_that_is_no_angle_fails_the_run_naming_the_runner(runner, words, tmp_path):
    ok, result, error, user_error = _execute(_task(runner, tmp_path))
    assert not ok and result is None and user_error
    assert error.startswith("runner: ") and words in error, error


@pytest.mark.parametrize("runner, angle", [("angle_numpy", 31.5), ("angle_numpy_0d", 31.5), ("angle_int", 31.0)])
def test_numeric_angles_of_any_numeric_type_are_kept(runner, angle, tmp_path):
    ok, result, error, _ = _execute(_task(runner, tmp_path))
    assert ok, error
    assert result["angle_deg"] == angle


@pytest.mark.parametrize("command", ["status", "report"])
def test_study_status_of_a_file_says_it_is_a_file(command, tmp_path, monkeypatch, capsys):
    path = write_toml(study_dict(), tmp_path / "study.toml")  # the config given where the folder belongs
    code, err = run_cli(monkeypatch, capsys, "study", command, str(path))
    assert code == 2
    assert err.strip() == f"error: DIR: {path} is a file, not a study folder; give the --dir of a `demcal calibrate` run"


def test_far_more_workers_than_cores_is_a_warning_before_they_start(tmp_path, monkeypatch, capsys):
    import demcal.study.executors as executors

    monkeypatch.setattr(executors, "default_workers", lambda: 2)
    path = write_toml(study_dict(), tmp_path / "study.toml")
    afile = tmp_path / "afile"
    afile.write_text("")
    # --dir a file: the study stops at its first check, after the warning (nothing is spawned)
    code, err = run_cli(monkeypatch, capsys, "calibrate", str(path), "--workers", "1000", "--dir", str(afile))
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2 and len(lines) == 2, err
    assert lines[0].startswith("warning: --workers: 1000 local worker processes on 2 core(s)"), lines[0]
    assert lines[1].startswith("error: --dir")
    code, err = run_cli(monkeypatch, capsys, "calibrate", str(path), "--workers", "8", "--dir", str(afile))
    assert [line for line in err.splitlines() if line.strip()][0].startswith("error: --dir")  # 4 x cores: quiet


def _status_stdout(study_dir, monkeypatch, capsys) -> str:
    from demcal import cli

    monkeypatch.setattr(sys, "argv", ["demcal", "study", "status", str(study_dir)])
    with pytest.raises(SystemExit) as info:
        cli.main()
    assert info.value.code == 0
    return " ".join(capsys.readouterr().out.split())


def test_status_of_a_finished_study_says_what_its_left_over_queued_runs_are(tmp_path, planted_study, monkeypatch,
                                                                            capsys):
    import shutil

    from demcal.study.store import StudyStore

    study_dir = tmp_path / "study"
    shutil.copytree(planted_study[2], study_dir)
    assert "not part of the finished study" not in _status_stdout(study_dir, monkeypatch, capsys)
    # an interrupted run planned these under an earlier config; the study then finished with another
    with StudyStore(study_dir) as store:
        for point in (1, 2):
            store.mark_queued(f"earlier-config-{point}", stage="steepest_ascent", point=point, replicate=0,
                              param_hash="x", params={"tea_tea_static_friction": 0.7}, seed=point,
                              out_dir=f"runs/steepest_ascent/p{point:03d}")
        store.mark_running("earlier-config-1")
    out = _status_stdout(study_dir, monkeypatch, capsys)
    assert "2 run(s) still marked queued or running are not part of the finished study" in out, out


@pytest.mark.parametrize("key, value, words", [("batch", True, "whole number"), ("max_runs", "60", "whole number"),
                                               ("probability", "0.9", "without quotes")])
def test_surrogate_options_keep_toml_types(key, value, words):
    with pytest.raises(DemcalError, match=f"^strategy.{key}: .*{words}"):
        parse_study_config(study_dict(strategy={"name": "surrogate", key: value}))
    cfg = parse_study_config(study_dict(strategy={"name": "surrogate", "length_scale_bounds": [0.5, 50]}))
    assert cfg.strategy_options.length_scale_bounds == (0.5, 50.0)  # a TOML array, read as the pair


def test_a_folder_holding_another_study_is_refused_before_it_is_touched(tmp_path, planted_study, monkeypatch,
                                                                       capsys):
    """`--dir` of another study: it would have run there and overwritten that study's result and report."""
    import shutil

    study_dir = tmp_path / "study"
    shutil.copytree(planted_study[2], study_dir)
    result = (study_dir / "result.json").read_bytes()
    store = (study_dir / "study.sqlite").read_bytes()
    other = write_toml(study_dict(study={"name": "another", "seed": 3}, target={"angle_deg": 30.0}),
                       tmp_path / "another.toml")
    code, err = run_cli(monkeypatch, capsys, "calibrate", str(other), "--dir", str(study_dir), "--quiet")
    assert code == 2
    assert err.strip() == (f"error: --dir: {study_dir} holds the study 'planted', not 'another': running this config "
                           "there would overwrite its result, report and exports; give another --dir (the default "
                           "is study-another), or set study.name = 'planted' to resume that study")
    assert (study_dir / "result.json").read_bytes() == result and (study_dir / "study.sqlite").read_bytes() == store
    # the same study with a changed config resumes there as before (its finished runs are reused)
    same = write_toml(study_dict(verification={"runs": 6}), tmp_path / "same.toml")
    code, _ = run_cli(monkeypatch, capsys, "calibrate", str(same), "--dir", str(study_dir), "--quiet", "--workers", "1")
    assert code == 0


def test_status_counts_only_the_finished_studys_own_runs(tmp_path, planted_study, monkeypatch, capsys):
    import re
    import shutil
    import time

    from demcal.study.store import StudyStore

    study_dir = tmp_path / "study"
    shutil.copytree(planted_study[2], study_dir)
    screening_runs = sum(run.stage == "screening" for run in StudyStore(study_dir, read_only=True).runs())

    def screening_finished(out: str) -> int:
        return int(re.search(r"screening\W+(\d+)", out).group(1))

    out = _status_stdout(study_dir, monkeypatch, capsys)
    assert screening_finished(out) == screening_runs and "not part of this result" not in out
    # the same study resumed after a change of its ranges: the earlier config's screening runs stay in the store
    with StudyStore(study_dir) as store:
        for point in (1, 2, 3):
            run_id = f"earlier-ranges-{point}"
            store.mark_queued(run_id, stage="screening", point=point, replicate=0, param_hash="x",
                              params={"tea_tea_static_friction": 0.7}, seed=point, out_dir=f"runs/screening/q{point}")
            store.record_finished(run_id, result={"angle_deg": 30.0}, started_at=time.time(), finished_at=time.time(),
                                  wall_time_s=1.0, engine_version="test", host="test")
    out = _status_stdout(study_dir, monkeypatch, capsys)
    assert screening_finished(out) == screening_runs, out  # was screening_runs + 3
    assert "3 finished or failed run(s) in the store are not part of this result" in out, out
