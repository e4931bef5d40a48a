"""One writer per study directory: an exclusive lock on ``DIR/.lock``.

The process that writes a study (``demcal calibrate``, ``demcal study rebuild``; in the library,
every :class:`~demcal.study.store.StudyStore` opened for writing) holds ``fcntl.flock(LOCK_EX)`` on
the open lock file. The kernel drops a flock when its holder dies, however it dies (``kill -9``
included), so a lock left by a dead process is never mistaken for a live one: the next writer takes
it over and says whose it was. The file itself holds the holder's PID, host, start time and command
(JSON), only to name the holder in messages and in ``demcal study status``; it is emptied on release.

Within one process the lock is re-entrant (a count per directory): the CLI takes it before it logs
anything and the store takes it again when it opens, without refusing itself.

Where a file system does not support flock (``ENOLCK``/``EOPNOTSUPP``: some network mounts), the
file's contents decide: a holder on this host whose PID runs with the recorded process start time
is live; a holder on another host is assumed live (its process cannot be seen from here).
"""

from __future__ import annotations

import datetime as _dt
import errno
import fcntl
import json
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from demcal.errors import DemcalError, one_line, warn

LOCK_NAME = ".lock"
# A probe by `demcal study status` holds a shared lock for microseconds: retry that long, not more.
_RETRY_S = 1.0
_NO_FLOCK = {errno.ENOLCK, errno.EOPNOTSUPP, errno.ENOSYS, errno.EINVAL}


class StudyLocked(DemcalError):
    """Another live process writes this study directory."""


@dataclass(frozen=True)
class LockHolder:
    """Who holds (or last held) a study's lock, as its lock file says."""

    pid: int | None
    host: str | None
    started_at: float | None
    command: str | None
    process_start: int | None = None  # /proc/PID/stat start time (clock ticks after boot): guards PID reuse

    @classmethod
    def of_this_process(cls) -> "LockHolder":
        return cls(os.getpid(), socket.gethostname(), time.time(), one_line(" ".join(_command()))[:300],
                   _process_start(os.getpid()))

    @classmethod
    def parse(cls, text: str) -> "LockHolder | None":
        try:
            data = json.loads(text)
        except ValueError:
            return None
        if not isinstance(data, dict):
            return None

        def typed(key: str, kind: type):
            value = data.get(key)
            return value if isinstance(value, kind) and not isinstance(value, bool) else None

        return cls(typed("pid", int), typed("host", str), typed("started_at", (int, float)),  # type: ignore[arg-type]
                   typed("command", str), typed("process_start", int))

    def to_json(self) -> str:
        return json.dumps({"pid": self.pid, "host": self.host, "started_at": self.started_at,
                           "started": _when(self.started_at), "command": self.command,
                           "process_start": self.process_start}, sort_keys=True) + "\n"

    def describe(self) -> str:
        """``PID 1234 on host h (since 2026-12-15 10:11:12: demcal calibrate ...)``"""
        who = f"PID {self.pid if self.pid is not None else '?'} on host {self.host or '?'}"
        details = [f"since {_when(self.started_at)}"] if self.started_at else []
        if self.command:
            details.append(self.command if len(self.command) <= 120 else self.command[:117] + "...")
        return f"{who} ({': '.join(details)})" if details else who

    def is_this_host(self) -> bool:
        return self.host == socket.gethostname()

    def runs_here(self) -> bool:
        """True when this holder's process still runs on this host (same PID and start time)."""
        if self.pid is None or not self.is_this_host():
            return False
        start = _process_start(self.pid)
        if start is None:
            return _pid_exists(self.pid)
        return self.process_start is None or start == self.process_start


def lock_path(study_dir: str | Path) -> Path:
    return Path(study_dir) / LOCK_NAME


class StudyLock:
    """The held lock of one study directory (use :func:`acquire`; ``release()`` or ``with``)."""

    def __init__(self, key: str, path: Path):
        self._key = key
        self.path = path
        self._released = False

    def release(self) -> None:
        if self._released:
            return
        self._released = True
        with _REGISTRY_LOCK:
            held = _HELD.get(self._key)
            if held is None or held.pid != os.getpid():
                return
            held.count -= 1
            if held.count > 0:
                return
            del _HELD[self._key]
        try:
            os.ftruncate(held.fd, 0)  # a released lock names nobody
        except OSError:
            pass
        try:
            if held.flock:
                fcntl.flock(held.fd, fcntl.LOCK_UN)
        finally:
            os.close(held.fd)

    def __enter__(self) -> "StudyLock":
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


@dataclass
class _Held:
    fd: int
    count: int
    pid: int
    flock: bool


_HELD: dict[str, _Held] = {}
_REGISTRY_LOCK = threading.Lock()


def acquire(study_dir: str | Path, *, field: str | None = None) -> StudyLock:
    """Take the exclusive lock of ``study_dir`` (created if needed), or raise StudyLocked naming the holder.

    A lock left by a process that is no longer running is taken over, with a DemcalWarning naming it.
    """
    directory = Path(study_dir)
    directory.mkdir(parents=True, exist_ok=True)
    path = lock_path(directory)
    key = os.path.realpath(path)
    with _REGISTRY_LOCK:
        held = _HELD.get(key)
        if held is not None and held.pid == os.getpid():
            held.count += 1
            return StudyLock(key, path)
        fd = _open_lock_file(path, field)
        try:
            flock = _take(fd, path, field)
            previous = LockHolder.parse(_read(fd))
            me = LockHolder.of_this_process()
            os.ftruncate(fd, 0)
            os.pwrite(fd, me.to_json().encode(), 0)
        except BaseException:
            os.close(fd)
            raise
        _HELD[key] = _Held(fd, 1, os.getpid(), flock)
    if previous is not None and previous.pid is not None and (previous.pid, previous.host) != (me.pid, me.host):
        warn(f"took over the lock of {directory} left by {previous.describe()}, which is no longer running "
             "(it was interrupted: its finished runs are kept and the study resumes)", field=field)
    return StudyLock(key, path)


def holder(study_dir: str | Path) -> tuple[LockHolder | None, bool]:
    """(who the lock file names, whether that holder is live); never writes, works in a read-only folder."""
    path = lock_path(study_dir)
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CLOEXEC)
    except FileNotFoundError:
        return None, False
    except OSError:
        return None, False
    try:
        text = _read(fd)
        named = LockHolder.parse(text)
        try:
            fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
        except BlockingIOError:
            # held; if the file was being written, read it again
            if named is None:
                time.sleep(0.05)
                named = LockHolder.parse(_read(fd))
            return named or LockHolder(None, None, None, None), True
        except OSError as exc:
            if exc.errno not in _NO_FLOCK:
                raise
            return named, bool(named and _live_by_contents(named))
        fcntl.flock(fd, fcntl.LOCK_UN)
        return named, False
    finally:
        os.close(fd)


def describe_lock(study_dir: str | Path) -> str:
    """One line for `demcal study status`: the live holder, or none (and a stale holder's name)."""
    named, live = holder(study_dir)
    if live:
        return f"lock: held by {named.describe() if named and named.pid is not None else 'a running process'}"
    if named is not None and named.pid is not None:
        return (f"lock: none (the last holder, {named.describe()}, ended without releasing it; the next "
                "`demcal calibrate` takes it over and resumes)")
    return "lock: none (no demcal process is writing this study)"


# --- helpers ------------------------------------------------------------------------------


def _open_lock_file(path: Path, field: str | None) -> int:
    try:
        return os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o644)
    except OSError as exc:
        raise DemcalError(f"cannot open the study lock {path} ({one_line(exc.strerror or exc)}); the study "
                          "folder must be writable to run a study", field=field) from None


def _take(fd: int, path: Path, field: str | None) -> bool:
    """flock(LOCK_EX) with a short retry (True), or the contents rule where flock is unsupported (False)."""
    deadline = time.monotonic() + _RETRY_S
    while True:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            return True
        except BlockingIOError:
            if time.monotonic() < deadline:
                time.sleep(0.02)
                continue
            named = LockHolder.parse(_read(fd))
            raise _locked(path, named, field) from None
        except OSError as exc:
            if exc.errno not in _NO_FLOCK:
                raise
            named = LockHolder.parse(_read(fd))
            if named is not None and named.pid is not None and _live_by_contents(named):
                raise _locked(path, named, field) from None
            return False


def _locked(path: Path, named: LockHolder | None, field: str | None) -> StudyLocked:
    directory = path.parent
    if named is None or named.pid is None:
        return StudyLocked(f"{directory} is in use by another demcal process (its lock {path} names no holder "
                           "yet); wait for it to finish or stop it, then run the command again", field=field)
    if named.is_this_host() and not named.runs_here():
        # the recorded process is gone but a child it forked still holds the open lock file
        return StudyLocked(f"{directory} is locked by a process started by {named.describe()}, which is no "
                           "longer running; stop the worker processes it left behind, then run the command "
                           "again to resume", field=field)
    stop = f"kill {named.pid}" if named.is_this_host() else f"on {named.host}: kill {named.pid}"
    return StudyLocked(f"{directory} is in use by {named.describe()}; wait for it to finish, or stop it "
                       f"({stop}) and run the command again to resume (finished runs are kept)", field=field)


def _live_by_contents(named: LockHolder) -> bool:
    if named.is_this_host():
        return named.runs_here()
    return True  # another host: its process cannot be checked from here


def _read(fd: int) -> str:
    try:
        return os.pread(fd, 65536, 0).decode("utf-8", errors="replace")
    except OSError:
        return ""


def _command() -> list[str]:
    argv = list(sys.argv) or ["python"]
    name = Path(argv[0]).name
    if name in ("demcal", "__main__.py", "cli.py") or argv[0].endswith("demcal/cli.py"):
        argv[0] = "demcal"
    return argv


def _when(epoch: float | None) -> str:
    if not epoch:
        return "?"
    return _dt.datetime.fromtimestamp(epoch).strftime("%Y-%m-%d %H:%M:%S")


def _process_start(pid: int) -> int | None:
    """Start time of process ``pid`` in clock ticks after boot (/proc/PID/stat field 22), or None."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    try:
        return int(stat[stat.rindex(")") + 2:].split()[19])
    except (ValueError, IndexError):
        return None


def _pid_exists(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True
