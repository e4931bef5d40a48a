"""The study store refuses damage before any run, `status` never writes, and `demcal study rebuild`
recovers a damaged store from the run manifests so that `calibrate` resumes without repeating a run."""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import sqlite3
import subprocess
import sys
import tempfile
from contextlib import closing
from pathlib import Path

import pytest

from demcal.errors import DemcalError
from demcal.study.manifest import MANIFEST_NAME, read_run_manifest, run_folders
from demcal.study.store import STORE_NAME, StoreDamaged, StudyStore
from study_helpers import study_dict, write_toml
from study_helpers import run_demcal as demcal

JUNK = bytes(random.Random(7).randrange(256) for _ in range(4000))


def one_error_line(err: str) -> str:
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert "Traceback" not in err and "rerun with --debug" not in err, err
    return lines[0]


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def listing(directory: Path) -> dict[str, tuple[int, int]]:
    """Every file below ``directory`` with its size and mtime (what a run or a write would change)."""
    return {str(p.relative_to(directory)): (p.stat().st_size, p.stat().st_mtime_ns)
            for p in sorted(directory.rglob("*"))}


@pytest.fixture
def finished(planted_study, tmp_path) -> Path:
    """A copy of the finished planted study (39 runs, each folder with its manifest)."""
    _, _, directory = planted_study
    copy = tmp_path / "study"
    shutil.copytree(directory, copy)
    return copy


def truncate(path: Path) -> None:
    os.truncate(path, path.stat().st_size // 2)


def overwrite_with_text(path: Path) -> None:
    path.write_text("sample,mass_g\n1,1.15\n")  # e.g. a CSV saved over it


def random_bytes(path: Path) -> None:
    path.write_bytes(JUNK)


def zero_bytes(path: Path) -> None:
    path.write_bytes(b"")


def removed(path: Path) -> None:
    path.unlink()


def damaged_mid_way(path: Path) -> None:
    """One page in the middle of the file overwritten with random bytes (a bad sector, a stray write)."""
    data = bytearray(path.read_bytes())
    page = len(data) // 4096 // 2
    data[page * 4096:(page + 1) * 4096] = bytes(random.Random(3).randrange(256) for _ in range(4096))
    path.write_bytes(bytes(data))


def damaged_inside_a_value(path: Path) -> None:
    """The file's structure intact, one run's result cut short (quick_check alone passes this)."""
    with closing(sqlite3.connect(path)) as conn, conn:
        conn.execute("UPDATE runs SET result_json = '{\"angle_deg\": 3' WHERE rowid = 7")
    with closing(sqlite3.connect(f"file:{path}?mode=ro&immutable=1", uri=True)) as conn:
        assert conn.execute("PRAGMA quick_check").fetchall() == [("ok",)]


def another_database(path: Path) -> None:
    path.unlink()
    with closing(sqlite3.connect(path)) as conn, conn:
        conn.execute("CREATE TABLE readings (mass_g REAL)")


FAULTS = {
    "truncated": (truncate, "truncated"),
    "overwritten": (overwrite_with_text, "not an SQLite database"),
    "random-bytes": (random_bytes, "not an SQLite database"),
    "zero-bytes-with-runs": (zero_bytes, "is empty, but"),
    "missing-with-runs": (removed, "is missing, but"),
    "damaged-mid-way": (damaged_mid_way, "malformed"),
    "damaged-inside-a-value": (damaged_inside_a_value, "run row"),
    "another-database": (another_database, "not a demcal study store"),
}


@pytest.mark.parametrize("fault", FAULTS, ids=list(FAULTS))
def test_each_store_fault_is_one_line_naming_the_file_and_the_way_out(fault, finished, tmp_path, capsys):
    damage, words = FAULTS[fault]
    store = finished / STORE_NAME
    damage(store)
    before = listing(finished)
    for command in (("study", "status", finished), ("study", "report", finished)):
        code, out, err = demcal(capsys, *command)
        line = one_error_line(err)
        assert code == 2 and out == ""
        assert str(store) in line and words in line and f"demcal study rebuild {finished}" in line, line
        assert "39 finished run(s)" in line
    # calibrate: refused before any run -- a new seed would need 39 new runs; none is started or written
    config = write_toml(study_dict(study={"name": "planted", "seed": 12}), tmp_path / "other-seed.toml")
    code, out, err = demcal(capsys, "calibrate", config, "--dir", finished, "--quiet", "--workers", "1")
    line = one_error_line(err)
    assert code == 2 and out == "" and words in line
    after = listing(finished)
    after.pop(".lock", None)  # the writer's lock file (empty again)
    before.pop(".lock", None)
    assert after == before  # nothing written into the damaged file, no run folder added
    with pytest.raises(StoreDamaged, match="demcal study rebuild"):
        StudyStore(finished)  # the library refuses too


def test_a_mid_way_damaged_store_of_an_unfinished_study_runs_nothing(planted_study, tmp_path, capsys):
    """The issue's case: calibrate ran 12 screening runs into such a file before it crashed."""
    _, _, directory = planted_study
    study = tmp_path / "study"
    shutil.copytree(directory, study)
    with closing(sqlite3.connect(study / STORE_NAME, isolation_level=None)) as conn:  # it stopped after the screening
        conn.execute("DELETE FROM runs WHERE stage != 'screening'")
        conn.execute("DELETE FROM stages")
        conn.execute("VACUUM")  # no free pages: the damaged page below holds records
    for folder in run_folders(study):
        if folder.parent.name != "screening":
            shutil.rmtree(folder)
    damaged_mid_way(study / STORE_NAME)
    before = listing(study)
    config = write_toml(study_dict(), tmp_path / "study.toml")
    code, _, err = demcal(capsys, "calibrate", config, "--dir", study, "--quiet", "--workers", "1")
    assert code == 2 and "damaged" in one_error_line(err)
    after = listing(study)
    after.pop(".lock", None)
    before.pop(".lock", None)
    assert after == before


def test_a_zero_byte_store_without_runs_is_a_new_study(tmp_path):
    (tmp_path / "new").mkdir()
    (tmp_path / "new" / STORE_NAME).write_bytes(b"")
    with StudyStore(tmp_path / "new") as store:
        assert store.runs() == [] and store.meta("status") is None
    with closing(sqlite3.connect(tmp_path / "new" / STORE_NAME)) as conn:
        tables = {r[0] for r in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
    assert {"runs", "stages", "meta"} <= tables


def test_status_never_writes(finished, capsys):
    store = finished / STORE_NAME
    before, files = digest(store), listing(finished)
    code, out, _ = demcal(capsys, "study", "status", finished)
    assert code == 0 and "39 runs in the store" in out and "lock: none" in out
    assert digest(store) == before
    assert listing(finished) == files  # not even a -wal/-shm beside it


def _killed_writer(study: Path) -> None:
    """A writer that records one more run and dies without closing: its last write lives in the -wal."""
    code = (f"import os; from demcal.study.store import StudyStore; s = StudyStore({str(study)!r}); "
            "s.set_meta('killed_writer', 1); os._exit(9)")
    subprocess.run([sys.executable, "-c", code], check=False, timeout=60)
    assert Path(f"{study / STORE_NAME}-wal").stat().st_size > 0


def test_status_reads_the_log_of_a_killed_writer_without_writing_the_store(finished, capsys):
    _killed_writer(finished)
    before = digest(finished / STORE_NAME)
    with StudyStore(finished, read_only=True) as store:
        assert store.meta("killed_writer") == 1  # read through the write-ahead log
    code, out, err = demcal(capsys, "study", "status", finished)
    assert code == 0 and "lock: none (the last holder, PID" in out, err
    assert digest(finished / STORE_NAME) == before


def _as_nobody() -> list[str] | None:
    """A command prefix that drops root (setpriv to nobody), [] when not root, None when neither works."""
    if os.geteuid() != 0:
        return []
    setpriv = shutil.which("setpriv")
    if setpriv is None:
        return None
    prefix = [setpriv, "--reuid=65534", "--regid=65534", "--clear-groups"]
    probe = subprocess.run([*prefix, sys.executable, "-c", "import demcal.cli"], capture_output=True, timeout=120,
                           cwd="/")
    return prefix if probe.returncode == 0 else None  # e.g. a checkout nobody may not read


@pytest.mark.parametrize("with_log", [False, True], ids=["closed-store", "killed-writer-log"])
def test_status_works_in_a_read_only_folder(planted_study, with_log):
    prefix = _as_nobody()
    if prefix is None:
        pytest.skip("running as root, and no unprivileged user (setpriv) can run this Python: a read-only "
                    "folder cannot be tested")
    _, _, directory = planted_study
    base = Path(tempfile.mkdtemp(prefix="demcal-ro-", dir="/tmp"))  # traversable by the unprivileged user
    try:
        base.chmod(0o755)
        study = base / "study"
        shutil.copytree(directory, study)
        if with_log:
            _killed_writer(study)
        for path in [study, *study.rglob("*")]:
            path.chmod(0o555 if path.is_dir() else 0o444)
        before = listing(study)
        digest_before = digest(study / STORE_NAME)
        env = {**os.environ, "HOME": str(base), "MPLCONFIGDIR": str(base), "COLUMNS": "200"}
        r = subprocess.run([*prefix, sys.executable, "-m", "demcal.cli", "study", "status", str(study)],
                           capture_output=True, text=True, timeout=120, env=env, cwd="/")
        assert r.returncode == 0, r.stderr
        assert "39 runs in the store" in r.stdout and "lock: none" in r.stdout
        assert digest(study / STORE_NAME) == digest_before and listing(study) == before
        assert not os.access(study, os.W_OK) or os.geteuid() == 0
    finally:
        for path in [base, *base.rglob("*")]:
            if path.is_dir():
                path.chmod(0o755)
        shutil.rmtree(base)


# --- rebuild ------------------------------------------------------------------------------------


def test_every_finished_run_has_its_manifest(planted_study):
    _, _, directory = planted_study
    with StudyStore(directory, read_only=True) as store:
        runs = {r.run_id: r for r in store.runs()}
    folders = run_folders(directory)
    assert len(folders) == len(runs) == 39
    for folder in folders:
        m = read_run_manifest(folder / MANIFEST_NAME)
        r = runs[m.run_id]
        assert folder == directory / r.out_dir
        assert (m.stage, m.point, m.replicate, m.seed, m.params, m.result) == \
            (r.stage, r.point, r.replicate, r.seed, r.params, r.result)
        assert (m.started_at, m.finished_at, m.host, m.engine_version) == \
            (r.started_at, r.finished_at, r.host, r.engine_version)


def test_rebuild_then_calibrate_resumes_without_repeating_a_run(planted_study, finished, tmp_path, capsys):
    cfg, result, directory = planted_study
    with StudyStore(directory, read_only=True) as store:
        original = {r.run_id: r for r in store.runs()}
        original_stages = {s["name"]: s for s in store.stages()}
    store_path = finished / STORE_NAME
    damaged_mid_way(store_path)
    damaged = store_path.read_bytes()
    folders_before = {str(f): digest(f / MANIFEST_NAME) for f in run_folders(finished)}

    code, out, err = demcal(capsys, "study", "rebuild", finished)
    assert code == 0, err
    assert "recovered 39 finished run(s)" in out and "screening 12" in out and "lost:" not in out
    assert "stage records" in out and "recomputes" in out
    kept = list(finished.glob(f"{STORE_NAME}.damaged-*"))
    kept = [p for p in kept if not p.name.endswith(("-wal", "-shm"))]
    assert len(kept) == 1 and kept[0].read_bytes() == damaged  # the damaged file is kept as it was
    code, out, _ = demcal(capsys, "study", "status", finished)
    assert code == 0 and "39 runs in the store" in out

    config = write_toml(study_dict(), tmp_path / "study.toml")
    code, out, err = demcal(capsys, "calibrate", config, "--dir", finished, "--quiet", "--workers", "1")
    assert code == 0, err
    with StudyStore(finished, read_only=True) as store:
        runs = {r.run_id: r for r in store.runs()}
        stages = {s["name"]: s for s in store.stages()}
        calibrated = store.meta("calibrated")
    assert runs.keys() == original.keys()
    for run_id, r in runs.items():  # none ran again: the original timestamps, one execution each
        o = original[run_id]
        assert r.status == "finished" and r.executions == 1
        assert (r.started_at, r.finished_at, r.result, r.out_dir) == (o.started_at, o.finished_at, o.result, o.out_dir)
    assert {str(f): digest(f / MANIFEST_NAME) for f in run_folders(finished)} == folders_before
    # the stage records are recomputed to the uninterrupted study's
    assert calibrated == result.calibrated
    assert stages["screening"]["significant"] == original_stages["screening"]["significant"]
    assert stages["optimum"]["actual"] == original_stages["optimum"]["actual"]
    assert stages["verification"]["values_deg"] == original_stages["verification"]["values_deg"]


def test_rebuild_says_what_is_lost_and_only_that_is_run_again(planted_study, finished, capsys):
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    _, result, directory = planted_study
    with StudyStore(directory, read_only=True) as store:
        original = {r.run_id: r for r in store.runs()}
    folders = run_folders(finished)
    without = folders[:3]
    for folder in without:  # finished before manifests existed, or in flight when the store broke
        (folder / MANIFEST_NAME).unlink()
    edited = folders[5] / MANIFEST_NAME  # a manifest whose parameters were edited
    data = json.loads(edited.read_text())
    data["params"] = {k: v * 1.01 for k, v in data["params"].items()}
    edited.write_text(json.dumps(data))
    random_bytes(finished / STORE_NAME)

    code, out, err = demcal(capsys, "study", "rebuild", finished)
    assert code == 0, err
    assert "recovered 35 finished run(s)" in out
    assert "lost: 3 run folder(s) hold no manifest" in out
    assert f"lost: {edited.relative_to(finished)} not used (its run id does not match" in out

    lost = {read_run_manifest(directory / f.relative_to(finished) / MANIFEST_NAME).run_id
            for f in [*without, edited.parent]}
    rerun = run_study(parse_study_config(study_dict()), finished, inline=True, report=False)
    with StudyStore(finished, read_only=True) as store:
        runs = {r.run_id: r for r in store.runs()}
    assert runs.keys() == original.keys()
    again = {run_id for run_id, r in runs.items() if r.started_at != original[run_id].started_at}
    assert again == lost  # exactly the four runs the rebuild named as lost
    assert all(r.executions == 1 for r in runs.values())
    assert rerun.calibrated == result.calibrated


def test_rebuild_refuses_an_intact_store_unless_forced(finished, capsys):
    before = digest(finished / STORE_NAME)
    code, out, err = demcal(capsys, "study", "rebuild", finished)
    assert code == 2 and "is intact" in one_error_line(err) and "--force" in err
    assert digest(finished / STORE_NAME) == before
    code, out, err = demcal(capsys, "study", "rebuild", finished, "--force")
    assert code == 0 and "recovered 39" in out, err
    kept = [p for p in finished.glob(f"{STORE_NAME}.replaced-*") if not p.name.endswith(("-wal", "-shm"))]
    assert len(kept) == 1 and digest(kept[0]) == before


def test_rebuild_of_a_folder_without_a_study_is_one_line(tmp_path, capsys):
    code, _, err = demcal(capsys, "study", "rebuild", tmp_path)
    assert code == 2 and "holds no study" in one_error_line(err)
    code, _, err = demcal(capsys, "study", "rebuild", tmp_path / "nowhere")
    assert code == 2 and "is not a folder" in one_error_line(err)


def test_a_read_only_store_refuses_writes(finished):
    with StudyStore(finished, read_only=True) as store:
        with pytest.raises(RuntimeError, match="read-only"):
            store.set_meta("x", 1)


def test_status_of_an_empty_folder_or_store_is_one_line(tmp_path, capsys):
    code, _, err = demcal(capsys, "study", "status", tmp_path)
    assert code == 2 and "holds no study" in one_error_line(err)
    (tmp_path / STORE_NAME).write_bytes(b"")
    code, _, err = demcal(capsys, "study", "status", tmp_path)
    assert code == 2 and "is empty" in one_error_line(err)
    assert (tmp_path / STORE_NAME).read_bytes() == b""
    with pytest.raises(DemcalError):
        StudyStore(tmp_path / "none", read_only=True)
    assert not (tmp_path / "none").exists()
