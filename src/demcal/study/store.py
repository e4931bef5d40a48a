"""The durable study record: one SQLite file (WAL) in the study directory.

A row per run -- parameter hash, parameters, stage, seed, status, result, timestamps, wall time,
engine version, host -- plus one row per stage (its table, analysis and decisions) and a small
key/value table for the study itself. A finished run is written in one transaction, so a SIGKILL
at any moment loses at most the runs in flight; they are found as `running` and re-queued.
Only the study process writes (executors hand results back to it).

Opening is checked, before anything is read or written:

- ``StudyStore(dir)`` (the writer) takes the directory's exclusive lock (demcal.study.lock), then
  checks the file: its SQLite header and size, ``PRAGMA integrity_check`` (quick_check's superset),
  the demcal schema, and every row read back (JSON included). A store is created only where none
  exists (or it is zero bytes) *and* ``runs/`` holds no run folder; anything else that is not an
  intact store is :class:`StoreDamaged`, one line naming the file and the way out
  (``demcal study rebuild DIR``, which recovers it from the run manifests).
- ``StudyStore(dir, read_only=True)`` (``demcal study status`` / ``report``) opens it with SQLite's
  ``mode=ro`` (``immutable=1`` when no write-ahead log and no live writer exist, so nothing is
  created beside it either), runs ``PRAGMA quick_check`` and the same schema and row checks, and
  never writes; it works in a read-only folder.

SQLite keeps no checksums of the values themselves: a flipped bit inside a number that leaves the
row readable cannot be seen by any check of the file.
"""

from __future__ import annotations

import json
import os
import sqlite3
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator

from demcal.errors import DemcalError, one_line
from demcal.study import lock as study_lock
from demcal.study.manifest import manifest_paths, run_folders
from demcal.study.plain import jsonable

STORE_NAME = "study.sqlite"
SQLITE_HEADER = b"SQLite format 3\x00"
RUN_STATUSES = ("queued", "running", "finished", "failed")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY,
    stage TEXT NOT NULL,
    point INTEGER NOT NULL,
    replicate INTEGER NOT NULL,
    param_hash TEXT NOT NULL,
    params_json TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'finished', 'failed')),
    result_json TEXT,
    error TEXT,
    attempts INTEGER NOT NULL DEFAULT 0,
    executions INTEGER NOT NULL DEFAULT 0,
    queued_at REAL,
    started_at REAL,
    finished_at REAL,
    wall_time_s REAL,
    engine_version TEXT,
    host TEXT,
    out_dir TEXT
);
CREATE INDEX IF NOT EXISTS runs_stage ON runs (stage, point, replicate);
CREATE TABLE IF NOT EXISTS stages (
    name TEXT PRIMARY KEY,
    position INTEGER NOT NULL,
    status TEXT NOT NULL,
    payload_json TEXT NOT NULL,
    updated_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS meta (
    key TEXT PRIMARY KEY,
    value_json TEXT NOT NULL
);
"""


@dataclass(frozen=True)
class RunRecord:
    run_id: str
    stage: str
    point: int
    replicate: int
    param_hash: str
    params: dict[str, float]
    seed: int
    status: str
    result: dict[str, Any] | None
    error: str | None
    attempts: int
    executions: int
    queued_at: float | None
    started_at: float | None
    finished_at: float | None
    wall_time_s: float | None
    engine_version: str | None
    host: str | None
    out_dir: str | None


# Columns the code reads; a store lacking one is not a demcal study store.
_COLUMNS = {
    "runs": {"run_id", "stage", "point", "replicate", "param_hash", "params_json", "seed", "status", "result_json",
             "error", "attempts", "executions", "queued_at", "started_at", "finished_at", "wall_time_s",
             "engine_version", "host", "out_dir"},
    "stages": {"name", "position", "status", "payload_json", "updated_at"},
    "meta": {"key", "value_json"},
}


class StoreDamaged(DemcalError):
    """The study store cannot be trusted (truncated, overwritten, malformed, missing beside runs)."""


class StudyStore:
    """SQLite store of one study directory.

    ``StudyStore(dir)`` writes: it holds the directory's lock while open and creates the store only
    in a new study directory. ``StudyStore(dir, read_only=True)`` reads and never writes.
    """

    def __init__(self, study_dir: str | Path, *, read_only: bool = False):
        self.dir = Path(study_dir)
        self.path = self.dir / STORE_NAME
        self.read_only = read_only
        self._lock: study_lock.StudyLock | None = None
        if read_only:
            self._conn = open_read_only(self.dir)
            return
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = study_lock.acquire(self.dir)
        try:
            self._conn = _open_for_writing(self.dir)
        except BaseException:
            self._lock.release()
            raise

    def close(self) -> None:
        try:
            self._conn.close()
        finally:
            if self._lock is not None:
                self._lock.release()
                self._lock = None

    def __enter__(self) -> "StudyStore":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def _transaction(self, sql: str, args: tuple[Any, ...]) -> None:
        if self.read_only:
            raise RuntimeError(f"{self.path} was opened read-only")
        self._conn.execute("BEGIN IMMEDIATE")
        try:
            self._conn.execute(sql, args)
            self._conn.execute("COMMIT")
        except BaseException:
            self._conn.execute("ROLLBACK")
            raise

    # --- runs ---------------------------------------------------------------------------

    def get_run(self, run_id: str) -> RunRecord | None:
        row = self._conn.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,)).fetchone()
        return _record(row) if row else None

    def runs(self, stage: str | None = None) -> list[RunRecord]:
        if stage is None:
            rows = self._conn.execute("SELECT * FROM runs ORDER BY queued_at, stage, point, replicate").fetchall()
        else:
            rows = self._conn.execute(
                "SELECT * FROM runs WHERE stage = ? ORDER BY point, replicate", (stage,)
            ).fetchall()
        return [_record(row) for row in rows]

    def mark_queued(self, run_id: str, *, stage: str, point: int, replicate: int, param_hash: str,
                    params: dict[str, float], seed: int, out_dir: str) -> None:
        """Insert a planned run (or re-queue an unfinished one); never touches a finished row."""
        self._transaction(
            """INSERT INTO runs (run_id, stage, point, replicate, param_hash, params_json, seed, status,
                                 queued_at, out_dir)
               VALUES (?, ?, ?, ?, ?, ?, ?, 'queued', ?, ?)
               ON CONFLICT(run_id) DO UPDATE SET status = 'queued', error = NULL
               WHERE runs.status != 'finished'""",
            (run_id, stage, point, replicate, param_hash, json.dumps(params, sort_keys=True), seed, time.time(), out_dir),
        )

    def mark_running(self, run_id: str) -> None:
        self._transaction(
            "UPDATE runs SET status = 'running', attempts = attempts + 1 WHERE run_id = ? AND status != 'finished'",
            (run_id,),
        )

    def record_finished(self, run_id: str, *, result: dict[str, Any], started_at: float, finished_at: float,
                        wall_time_s: float, engine_version: str, host: str) -> None:
        """The one transaction that makes a run durable."""
        self._transaction(
            """UPDATE runs SET status = 'finished', result_json = ?, error = NULL, started_at = ?, finished_at = ?,
                   wall_time_s = ?, engine_version = ?, host = ?, executions = executions + 1
               WHERE run_id = ? AND status != 'finished'""",
            (json.dumps(result, sort_keys=True), started_at, finished_at, wall_time_s, engine_version, host, run_id),
        )

    def record_failed(self, run_id: str, *, error: str, started_at: float | None = None,
                      finished_at: float | None = None, host: str | None = None, executions: int = 0) -> None:
        self._transaction(
            """UPDATE runs SET status = 'failed', error = ?, started_at = COALESCE(?, started_at),
                   finished_at = COALESCE(?, finished_at), host = COALESCE(?, host), executions = executions + ?
               WHERE run_id = ? AND status != 'finished'""",
            (error, started_at, finished_at, host, executions, run_id),
        )

    def result_runs(self) -> tuple[list[RunRecord], list[RunRecord]]:
        """(the runs of the study's result, the store's other runs): a finished study records its
        run ids (meta run_ids); a study resumed with a changed config leaves the earlier config's
        runs in the store beside them. Before it finishes (or for an older store) every run is its own."""
        stored = self.runs()
        used = set(self.meta("run_ids") or []) if self.meta("status") == "finished" else set()
        if not used:
            return stored, []
        return [r for r in stored if r.run_id in used], [r for r in stored if r.run_id not in used]

    def counts(self) -> dict[str, dict[str, int]]:
        """stage -> status -> number of runs."""
        out: dict[str, dict[str, int]] = {}
        for row in self._conn.execute("SELECT stage, status, COUNT(*) AS n FROM runs GROUP BY stage, status"):
            out.setdefault(row["stage"], {})[row["status"]] = row["n"]
        return out

    # --- stages and meta ------------------------------------------------------------------

    def save_stage(self, name: str, position: int, status: str, payload: dict[str, Any]) -> None:
        self._transaction(
            """INSERT INTO stages (name, position, status, payload_json, updated_at) VALUES (?, ?, ?, ?, ?)
               ON CONFLICT(name) DO UPDATE SET position = excluded.position, status = excluded.status,
                   payload_json = excluded.payload_json, updated_at = excluded.updated_at""",
            (name, position, status, json.dumps(jsonable(payload), sort_keys=True), time.time()),
        )

    def stage(self, name: str) -> dict[str, Any] | None:
        row = self._conn.execute("SELECT * FROM stages WHERE name = ?", (name,)).fetchone()
        if row is None:
            return None
        return {"name": row["name"], "position": row["position"], "status": row["status"],
                "updated_at": row["updated_at"], **json.loads(row["payload_json"])}

    def stages(self) -> list[dict[str, Any]]:
        names = [row["name"] for row in self._conn.execute("SELECT name FROM stages ORDER BY position")]
        return [self.stage(name) for name in names]  # type: ignore[misc]

    def clear_stages_after(self, position: int) -> None:
        self._transaction("DELETE FROM stages WHERE position > ?", (position,))

    def set_meta(self, key: str, value: Any) -> None:
        self._transaction(
            "INSERT INTO meta (key, value_json) VALUES (?, ?) ON CONFLICT(key) DO UPDATE SET value_json = excluded.value_json",
            (key, json.dumps(jsonable(value), sort_keys=True)),
        )

    def meta(self, key: str, default: Any = None) -> Any:
        row = self._conn.execute("SELECT value_json FROM meta WHERE key = ?", (key,)).fetchone()
        return json.loads(row["value_json"]) if row else default

    def iter_meta(self) -> Iterator[tuple[str, Any]]:
        for row in self._conn.execute("SELECT key, value_json FROM meta ORDER BY key"):
            yield row["key"], json.loads(row["value_json"])


def _record(row: sqlite3.Row) -> RunRecord:
    return RunRecord(
        run_id=row["run_id"], stage=row["stage"], point=row["point"], replicate=row["replicate"],
        param_hash=row["param_hash"], params=json.loads(row["params_json"]), seed=row["seed"],
        status=row["status"], result=json.loads(row["result_json"]) if row["result_json"] else None,
        error=row["error"], attempts=row["attempts"], executions=row["executions"], queued_at=row["queued_at"],
        started_at=row["started_at"], finished_at=row["finished_at"], wall_time_s=row["wall_time_s"],
        engine_version=row["engine_version"], host=row["host"], out_dir=row["out_dir"],
    )


# --- opening, checked --------------------------------------------------------------------


def open_read_only(study_dir: str | Path) -> sqlite3.Connection:
    """A checked read-only connection to the store of ``study_dir`` (never writes; DemcalError if unusable)."""
    study_dir = Path(study_dir)
    if study_dir.exists() and not study_dir.is_dir():  # `demcal study status study.toml`
        raise DemcalError(f"{study_dir} is a file, not a study folder; give the --dir of a `demcal calibrate` run",
                          field="DIR")
    path = study_dir / STORE_NAME
    kind = _check_file(path, study_dir)
    if kind == "sqlite":
        conn = _connect_read_only(path, study_dir)
        try:
            if _verify(conn, path, study_dir, pragma="quick_check"):
                return conn
        except BaseException:
            conn.close()
            raise
        conn.close()
    folders = run_folders(study_dir)
    if kind == "absent" and not folders:
        raise DemcalError(f"{study_dir} holds no study ({STORE_NAME} missing); give the --dir of a `demcal "
                          "calibrate` run", field="DIR")
    if not folders:
        raise DemcalError(f"{path} is empty: no study has been recorded in {study_dir} yet; run `demcal calibrate "
                          f"CONFIG --dir {study_dir}`", field="DIR")
    raise _store_lost(path, study_dir, kind, len(folders))


def check_store(study_dir: str | Path) -> bool:
    """True for an intact store, False where a new one may be created; else StoreDamaged (or DemcalError).

    Reads only; the caller holds the lock (the writer, before it writes anything). A missing or zero-byte
    store may be created only where ``runs/`` holds no run folder.
    """
    study_dir = Path(study_dir)
    path = study_dir / STORE_NAME
    kind = _check_file(path, study_dir)
    if kind == "sqlite":
        conn = _connect_read_only(path, study_dir, lock_held=True)
        try:
            if _verify(conn, path, study_dir, pragma="integrity_check"):
                return True
        finally:
            conn.close()
        kind = "empty"
    folders = run_folders(study_dir)
    if folders:
        raise _store_lost(path, study_dir, kind, len(folders))
    return False


def _open_for_writing(study_dir: Path) -> sqlite3.Connection:
    path = study_dir / STORE_NAME
    is_new = not check_store(study_dir)  # nothing is written into a damaged file
    conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    conn.execute("PRAGMA journal_mode=WAL")
    conn.execute("PRAGMA synchronous=NORMAL")
    if is_new:
        conn.executescript(_SCHEMA)
    return conn


def create_store_file(path: str | Path) -> sqlite3.Connection:
    """A new, empty store at ``path`` (for `demcal study rebuild`, which holds the lock); refuses an existing file."""
    path = Path(path)
    if path.exists():
        raise FileExistsError(path)
    conn = sqlite3.connect(path, timeout=30.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    conn.executescript(_SCHEMA)
    return conn


def _check_file(path: Path, study_dir: Path) -> str:
    """'absent', 'empty' (zero bytes) or 'sqlite' (a plausible SQLite file); StoreDamaged otherwise."""
    wal = Path(f"{path}-wal")
    if not path.exists() and not path.is_symlink():
        if wal.is_file() and wal.stat().st_size > 0:
            raise _damaged(path, study_dir, f"missing, though its write-ahead log {wal.name} remains")
        return "absent"
    if not path.is_file():
        raise _damaged(path, study_dir, "it is not a regular file")
    try:
        size = path.stat().st_size
        with path.open("rb") as handle:
            header = handle.read(100)
    except OSError as exc:
        raise DemcalError(f"cannot read the study store {path} ({one_line(exc.strerror or exc)}); check its "
                          "permissions", field="DIR") from None
    if size == 0:
        if wal.is_file() and wal.stat().st_size > 0:
            raise _damaged(path, study_dir, "zero bytes, though its write-ahead log holds data: it was truncated")
        return "empty"
    if not header.startswith(SQLITE_HEADER):
        raise _damaged(path, study_dir, f"not an SQLite database: it was overwritten; {_looks_like(header)}")
    if size < 100:
        raise _damaged(path, study_dir, f"truncated to {size} bytes")
    page_size = int.from_bytes(header[16:18], "big")
    page_size = 65536 if page_size == 1 else page_size
    pages = int.from_bytes(header[28:32], "big")
    # the in-header size is valid when the change counter equals the version-valid-for number; with a
    # write-ahead log beside it (a checkpoint cut short) SQLite completes the file from the log itself
    has_log = wal.is_file() and wal.stat().st_size > 0
    if header[24:28] == header[92:96] and pages > 0 and size < pages * page_size and not has_log:
        raise _damaged(path, study_dir, f"truncated: {size} bytes of the {pages * page_size} its header records")
    return "sqlite"


def _looks_like(header: bytes) -> str:
    text = header[:40].decode("utf-8", errors="replace")
    if header and "\ufffd" not in text and all(c.isprintable() or c in "\n\r\t" for c in text):
        return f"it holds text beginning {one_line(text)[:30]!r}"
    return "it holds bytes that are no database"


def _connect_read_only(path: Path, study_dir: Path, *, lock_held: bool = False) -> sqlite3.Connection:
    """mode=ro; with immutable=1 when there is no write-ahead log and no other writer (``lock_held``: we hold
    the lock), so the file alone is the whole store and nothing (-shm, -wal) is created beside it."""
    wal = Path(f"{path}-wal")
    has_log = wal.is_file() and wal.stat().st_size > 0
    writer = False if lock_held else study_lock.holder(study_dir)[1]
    uri = f"{path.resolve().as_uri()}?mode=ro" + ("" if has_log or writer else "&immutable=1")
    conn = sqlite3.connect(uri, uri=True, timeout=30.0, isolation_level=None)
    conn.row_factory = sqlite3.Row
    try:
        conn.execute("SELECT 1 FROM sqlite_master LIMIT 1").fetchall()
    except sqlite3.OperationalError as exc:
        if has_log and not os.access(study_dir, os.W_OK):
            conn.close()
            raise DemcalError(f"cannot read {path}: its write-ahead log ({wal.name}) holds the last records and "
                              f"SQLite must create {path.name}-shm beside it, which the read-only folder {study_dir} "
                              "does not allow; copy the study folder somewhere writable and look there",
                              field="DIR") from None
        if "database is locked" in str(exc):
            conn.close()
            raise DemcalError(f"{path} is locked by its writer ({one_line(exc)}); try again", field="DIR") from None
    except sqlite3.DatabaseError:
        pass  # _verify names the damage
    return conn


def _verify(conn: sqlite3.Connection, path: Path, study_dir: Path, *, pragma: str) -> bool:
    """SQLite's own check, the schema and every row read back; False for an SQLite file with no tables."""
    try:
        problems = [row[0] for row in conn.execute(f"PRAGMA {pragma}").fetchall()]
    except sqlite3.DatabaseError as exc:
        raise _damaged(path, study_dir, f"SQLite: {one_line(exc)}") from None
    if problems != ["ok"]:
        more = f" and {len(problems) - 1} more problem(s)" if len(problems) > 1 else ""
        first = one_line(problems[0]).replace("*** in database main ***", "").strip()
        raise _damaged(path, study_dir, f"PRAGMA {pragma}: {first}{more}")
    try:
        tables = {row[0] for row in conn.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
        if not tables:
            return False
        missing = sorted(set(_COLUMNS) - tables)
        if missing:
            raise _damaged(path, study_dir, f"an SQLite database, but not a demcal study store: no table "
                                            f"{', '.join(missing)}")
        for table, columns in _COLUMNS.items():
            have = {row[1] for row in conn.execute(f"PRAGMA table_info({table})")}
            if not columns <= have:
                raise _damaged(path, study_dir, f"table {table} lacks column(s) {', '.join(sorted(columns - have))}")
        _read_every_row(conn)
    except sqlite3.DatabaseError as exc:
        raise _damaged(path, study_dir, f"SQLite: {one_line(exc)}") from None
    except _BadRow as exc:
        raise _damaged(path, study_dir, str(exc)) from None
    return True


class _BadRow(Exception):
    pass


def _read_every_row(conn: sqlite3.Connection) -> None:
    """Decode every row as the store's readers do (damage inside a value shows here, not mid-study)."""
    for index, row in enumerate(conn.execute("SELECT * FROM runs")):
        try:
            record = _record(row)
            if record.status not in RUN_STATUSES or not isinstance(record.params, dict):
                raise ValueError(f"status {record.status!r}")
        except (ValueError, TypeError, KeyError) as exc:
            raise _BadRow(f"run row {index + 1} cannot be read ({one_line(exc)[:120]})") from None
    for table, key, value in (("stages", "name", "payload_json"), ("meta", "key", "value_json")):
        for row in conn.execute(f"SELECT {key}, {value} FROM {table}"):
            try:
                json.loads(row[1])
            except (ValueError, TypeError) as exc:
                raise _BadRow(f"{table} row {row[0]!r} cannot be read ({one_line(exc)[:120]})") from None


def way_out(study_dir: str | Path, path: str | Path | None = None) -> str:
    """What to do about a damaged or lost store, given what the run folders hold."""
    study_dir = Path(study_dir)
    path = Path(path) if path is not None else study_dir / STORE_NAME
    manifests = len(manifest_paths(study_dir))
    if manifests:
        kept = " (the damaged file is kept beside it)" if path.exists() else ""
        return (f"`demcal study rebuild {study_dir}` recovers it from the {manifests} finished run(s) recorded in "
                f"{study_dir / 'runs'}{kept}, then the same `demcal calibrate` resumes")
    if run_folders(study_dir):
        return (f"no run folder in {study_dir / 'runs'} holds a run manifest, so nothing can be recovered: move "
                f"{path} away and run `demcal calibrate` again to start the study afresh")
    return f"it holds nothing to recover: move it away and run `demcal calibrate` again to start afresh"


def _damaged(path: Path, study_dir: Path, reason: str) -> StoreDamaged:
    return StoreDamaged(f"the study store {path} is damaged ({reason}); {way_out(study_dir, path)}")


def _store_lost(path: Path, study_dir: Path, kind: str, folders: int) -> StoreDamaged:
    state = "missing" if kind == "absent" else "empty"
    return StoreDamaged(f"the study store {path} is {state}, but {study_dir / 'runs'} holds {folders} run folder(s): "
                        f"the store was lost, this is not a new study; {way_out(study_dir, path)}")


def count_runs(runs: Iterable[RunRecord]) -> dict[str, dict[str, int]]:
    """stage -> status -> number of the given runs (StudyStore.counts for a subset)."""
    out: dict[str, dict[str, int]] = {}
    for r in runs:
        out.setdefault(r.stage, {}).setdefault(r.status, 0)
        out[r.stage][r.status] += 1
    return out
