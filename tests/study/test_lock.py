"""One writer per study directory: a second `demcal calibrate` refuses naming the holder; a lock left
by a killed process is taken over; `demcal study status` shows the live holder."""

from __future__ import annotations

import errno
import os
import signal
import socket
import sqlite3
import subprocess
import sys
import time
from contextlib import closing
from pathlib import Path

import pytest

from demcal.errors import DemcalWarning
from demcal.study import lock as study_lock
from demcal.study.store import STORE_NAME, StudyStore
from study_helpers import PLANTED, study_dict, write_toml
from study_helpers import run_demcal as demcal


def finished_runs(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        with closing(sqlite3.connect(f"file:{db}?mode=ro", uri=True, timeout=5)) as conn:
            return conn.execute("SELECT COUNT(*) FROM runs WHERE status = 'finished'").fetchone()[0]
    except sqlite3.Error:
        return 0


def holder_process(study_dir: Path) -> subprocess.Popen:
    """Another process that holds the study's lock until killed."""
    code = (f"import time; from demcal.study.lock import acquire; lock = acquire({str(study_dir)!r}); "
            "print('held', flush=True); time.sleep(600)")
    process = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    assert process.stdout.readline().strip() == "held"
    return process


@pytest.mark.timeout(240)
def test_a_second_calibrate_refuses_naming_the_first_and_status_shows_it(tmp_path, capsys):
    config = write_toml(study_dict(runner_options={**PLANTED, "sleep_s": 0.15}), tmp_path / "study.toml")
    study_dir = tmp_path / "study"
    first = subprocess.Popen([sys.executable, "-m", "demcal.cli", "calibrate", str(config), "--dir", str(study_dir),
                              "--workers", "1", "--quiet"], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                             start_new_session=True)
    try:
        deadline = time.time() + 120
        while finished_runs(study_dir / STORE_NAME) < 3:
            assert first.poll() is None, first.stderr.read().decode()
            assert time.time() < deadline, "the first study did not progress"
            time.sleep(0.05)
        code, out, err = demcal(capsys, "calibrate", config, "--dir", study_dir, "--workers", "1", "--quiet")
        lines = [line for line in err.splitlines() if line.strip()]
        assert code == 2 and out == "" and len(lines) == 1, err
        assert f"PID {first.pid} on host {socket.gethostname()}" in lines[0] and "in use by" in lines[0]
        assert "demcal calibrate" in lines[0]  # what the holder runs
        code, out, err = demcal(capsys, "study", "status", study_dir)
        assert code == 0 and f"lock: held by PID {first.pid} on host {socket.gethostname()}" in out, err
        # kill -9 the first: the kernel drops its lock; the next calibrate takes it over and resumes
        os.killpg(first.pid, signal.SIGKILL)
        first.wait(timeout=30)
        code, out, err = demcal(capsys, "study", "status", study_dir)
        assert code == 0 and f"lock: none (the last holder, PID {first.pid}" in out
    finally:
        try:
            os.killpg(first.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    code, out, err = demcal(capsys, "calibrate", config, "--dir", study_dir, "--workers", "1", "--quiet")
    assert code == 0, err
    assert f"warning: --dir: took over the lock of {study_dir} left by PID {first.pid}" in err
    with StudyStore(study_dir, read_only=True) as store:
        runs = store.runs()
    # one writer at a time: every run executed once (two writers gave executions 39, attempts 78)
    assert len(runs) == 39 and all(r.status == "finished" and r.executions == 1 for r in runs)
    assert sum(r.attempts for r in runs) <= 39 + 1  # at most the run in flight at the kill started twice
    assert study_lock.lock_path(study_dir).read_text() == ""  # released: it names nobody
    code, out, _ = demcal(capsys, "study", "status", study_dir)
    assert "lock: none (no demcal process is writing this study)" in out


def test_every_writer_is_refused_while_another_process_holds_the_lock(tmp_path, capsys):
    study_dir = tmp_path / "study"
    holder = holder_process(study_dir)
    try:
        with pytest.raises(study_lock.StudyLocked, match=f"PID {holder.pid} on host"):
            StudyStore(study_dir)
        assert not (study_dir / STORE_NAME).exists()  # refused before the store is created
        (study_dir / "runs" / "screening" / "p001-r0-0123abcd").mkdir(parents=True)  # a study whose store was lost
        code, _, err = demcal(capsys, "study", "rebuild", study_dir)
        assert code == 2 and f"PID {holder.pid}" in err
        named, live = study_lock.holder(study_dir)
        assert live and named.pid == holder.pid and named.host == socket.gethostname()
        assert named.started_at is not None and named.started_at <= time.time()
    finally:
        holder.kill()
        holder.wait()


def test_a_stale_lock_of_a_killed_process_is_taken_over(tmp_path):
    study_dir = tmp_path / "study"
    holder = holder_process(study_dir)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    named, live = study_lock.holder(study_dir)
    assert named.pid == holder.pid and not live  # the file still names it; the kernel released the flock
    with pytest.warns(DemcalWarning, match=f"left by PID {holder.pid} on host .* no longer running"):
        with StudyStore(study_dir) as store:
            assert study_lock.holder(study_dir)[1]
            assert study_lock.holder(study_dir)[0].pid == os.getpid()
            store.set_meta("ok", True)


def test_the_lock_is_reentrant_in_one_process_and_released_by_the_last_holder(tmp_path):
    first = study_lock.acquire(tmp_path)
    second = study_lock.acquire(tmp_path)  # e.g. the CLI holds it and the store takes it again
    second.release()
    assert study_lock.holder(tmp_path)[1]
    probe = subprocess.run([sys.executable, "-c", f"from demcal.study.lock import acquire; acquire({str(tmp_path)!r})"],
                           capture_output=True, text=True, timeout=60)
    assert probe.returncode != 0 and f"PID {os.getpid()}" in probe.stderr  # another process is refused
    first.release()
    assert study_lock.holder(tmp_path) == (None, False)
    first.release()  # a second release is harmless


def test_without_flock_the_lock_file_decides(tmp_path, monkeypatch):
    """Where the file system has no flock (ENOLCK), a holder's PID, host and start time decide."""
    def no_flock(fd, operation):
        raise OSError(errno.ENOLCK, "No locks available")

    sleeper = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(600)"])
    try:
        monkeypatch.setattr(study_lock.fcntl, "flock", no_flock)
        path = study_lock.lock_path(tmp_path)
        live = study_lock.LockHolder(sleeper.pid, socket.gethostname(), time.time(), "demcal calibrate x",
                                     study_lock._process_start(sleeper.pid))
        path.write_text(live.to_json())
        with pytest.raises(study_lock.StudyLocked, match=f"PID {sleeper.pid}"):
            study_lock.acquire(tmp_path)
        assert study_lock.holder(tmp_path)[1]
        # the same PID with another start time: the PID was reused, the holder is gone
        path.write_text(study_lock.LockHolder(sleeper.pid, socket.gethostname(), time.time(), "x",
                                              (live.process_start or 0) + 12345).to_json())
        assert not study_lock.holder(tmp_path)[1]
        # another host: it cannot be checked from here, so it counts as live
        path.write_text(study_lock.LockHolder(1, "elsewhere", time.time(), "x", None).to_json())
        with pytest.raises(study_lock.StudyLocked, match="on elsewhere: kill 1"):
            study_lock.acquire(tmp_path)
    finally:
        sleeper.kill()
        sleeper.wait()
    path.write_text(live.to_json())  # its process has exited now
    with pytest.warns(DemcalWarning, match="no longer running"):
        study_lock.acquire(tmp_path).release()
