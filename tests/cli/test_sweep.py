"""Every command you can give `demcal`, fed bad input: one clear line and exit 2 (or a named
warning and exit 0), never a traceback, never a silent wrong result, never a partial output.

The cases and the classifier are in cli_sweep.py (`python tests/cli/cli_sweep.py` prints the counts).
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from cli_sweep import CASES, FALLBACK_TAG, ROOT, add_study_fixtures, counts, run_case, write_fixtures


@pytest.fixture(scope="module")
def fixtures(tmp_path_factory):
    d = write_fixtures(tmp_path_factory.mktemp("sweep") / "files")
    add_study_fixtures(d)
    return d


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_is_one_clear_line(case, fixtures, tmp_path):
    o = run_case(case, fixtures, tmp_path)
    assert not o.exception, o.exception
    expected = "named warning" if case.expect == "warning" else "clear error"
    assert o.verdict == expected, (o.code, o.stderr, o.leftovers)
    if case.expect == "error":
        assert o.stdout == "", o.stdout  # nothing printed as if it had worked
    assert not o.leftovers


def test_sweep_counts(fixtures, tmp_path):
    outcomes = []
    for i, case in enumerate(CASES):
        (tmp_path / str(i)).mkdir()
        outcomes.append(run_case(case, fixtures, tmp_path / str(i)))
    c = counts(outcomes)
    print(c)
    assert c["cases"] >= 150 and c["tracebacks"] == 0 and c["silent_wrong_results"] == 0
    assert c["fallback_lines"] == 0 and c["unclear"] == 0
    assert c["clear_errors"] + c["named_warnings"] == c["cases"]
    # every command: lab, particles, measure, doe, repose, calibrate, study status/report/rebuild, top level
    assert len(c["cases_per_command"]) >= 17


# --- the real console script, in its own process ------------------------------------------------

def demcal(*args, env=None):
    return subprocess.run([sys.executable, "-m", "demcal.cli", *args], capture_output=True, text=True, cwd=ROOT,
                          timeout=120, env={**os.environ, **(env or {})})


def test_console_script_prints_one_line_and_no_traceback(fixtures):
    for args in (["repose", str(fixtures / "binary.toml")], ["lab", "properties", str(fixtures / "folder.csv")],
                 ["repose", "repose-tiny", "--seed", "-1"], ["study", "status", str(fixtures / "damaged")]):
        r = demcal(*args)
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert r.returncode == 2 and len(lines) == 1 and lines[0].startswith("error:"), (args, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout


def test_debug_flag_and_variable_show_the_traceback(fixtures):
    r = demcal("--debug", "repose", str(fixtures / "binary.toml"))
    assert r.returncode != 0 and "Traceback (most recent call last)" in r.stderr and "DemcalError" in r.stderr
    r = demcal("study", "status", str(fixtures / "damaged"), env={"DEMCAL_DEBUG": "1"})
    assert "Traceback (most recent call last)" in r.stderr and "StoreDamaged" in r.stderr


def test_fallback_names_the_exception_type_and_the_debug_flag(fixtures, monkeypatch, capsys):
    """No sweep case reaches the safety net any more; an OSError/sqlite3.Error no check named still would."""
    import sqlite3

    from demcal.cli import main
    from demcal.study import store

    def broken(*args, **kwargs):
        raise sqlite3.DatabaseError("disk I/O error")

    monkeypatch.setattr(store, "open_read_only", broken)
    with pytest.raises(SystemExit) as info:
        main(["study", "status", str(fixtures / "intact")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and FALLBACK_TAG in err and "DatabaseError" in err and len(err.splitlines()) == 1


def test_no_arguments_shows_the_help(capsys):
    from demcal.cli import main

    with pytest.raises(SystemExit) as info:
        main([])
    shown = capsys.readouterr()
    assert info.value.code == 2 and "Usage: demcal" in shown.out + shown.err
    with pytest.raises(SystemExit) as info:
        main(["--help"])
    assert info.value.code == 0 and "Usage: demcal" in capsys.readouterr().out
