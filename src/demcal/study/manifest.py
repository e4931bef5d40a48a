"""The run manifest: a small JSON file in each finished run's folder (``runs/STAGE/pNNN-rR-ID/manifest.json``).

The study process writes it (atomically) at the moment it records the run as finished in the store,
so the run folders hold everything needed to rebuild the store's run table if ``study.sqlite`` is
damaged (``demcal study rebuild DIR``): the full run id, stage, point, replicate, parameters, seed,
result, timestamps, host and engine version. The store stays the record; the manifest is its backup.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass, fields, is_dataclass
from pathlib import Path
from typing import Any

from demcal.errors import one_line, warn, write_atomic

MANIFEST_NAME = "manifest.json"
MANIFEST_FORMAT = "demcal-run-manifest/1"
RUNS_DIR = "runs"


@dataclass(frozen=True)
class RunManifest:
    run_id: str
    stage: str
    point: int
    replicate: int
    params: dict[str, float]
    seed: int
    result: dict[str, Any]
    started_at: float
    finished_at: float
    wall_time_s: float
    host: str
    engine_version: str
    context_hash: str | None = None  # the simulation context whose hash is part of run_id (lets rebuild re-derive it)
    runner: str | None = None
    recorded_at: float | None = None

    def to_json(self) -> str:
        # the store's own encoding (json.dumps, sorted keys), so a rebuilt row holds the same values
        return json.dumps({"format": MANIFEST_FORMAT, **asdict(self)}, sort_keys=True, indent=1) + "\n"


class ManifestError(ValueError):
    """A manifest that cannot be used (its reason is the message)."""


def _as_mapping(record: Any) -> dict[str, Any]:
    """The study's typed records (RunTask, RunOutcome dataclasses) or plain dicts, as a mapping."""
    if is_dataclass(record):
        return {f.name: getattr(record, f.name) for f in fields(record)}
    return dict(record)


def write_run_manifest(task: Any, outcome: Any, *, context_hash: str | None = None) -> Path | None:
    """Write the manifest of a finished run into its folder (``task["out_dir"]``); return its path.

    ``task`` is the executor's task (a RunTask or a dict: run_id, stage, point, replicate, params, seed, out_dir, runner),
    ``outcome`` the finished outcome (result, started_at, finished_at, wall_time_s, host, engine_version).
    A manifest that cannot be written is a warning, not a lost run: the store still records the run.
    """
    task, outcome = _as_mapping(task), _as_mapping(outcome)
    manifest = RunManifest(
        run_id=str(task["run_id"]), stage=str(task["stage"]), point=int(task["point"]),
        replicate=int(task["replicate"]), params={k: float(v) for k, v in task["params"].items()},
        seed=int(task["seed"]), result=outcome["result"], started_at=float(outcome["started_at"]),
        finished_at=float(outcome["finished_at"]), wall_time_s=float(outcome["wall_time_s"]),
        host=str(outcome["host"]), engine_version=str(outcome["engine_version"]), context_hash=context_hash,
        runner=task.get("runner"), recorded_at=time.time())
    path = Path(task["out_dir"]) / MANIFEST_NAME
    try:
        return write_atomic(path, manifest.to_json())
    except OSError as exc:
        warn(f"cannot write the run manifest {path} ({one_line(exc.strerror or exc)}); the run is recorded in "
             "the store, but `demcal study rebuild` could not recover it from its folder", field="runs")
        return None


def read_run_manifest(path: str | Path) -> RunManifest:
    """A manifest read back and checked, or ManifestError with the reason."""
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise ManifestError(f"cannot read it ({one_line(exc.strerror or exc)})") from None
    except ValueError as exc:
        raise ManifestError(f"not JSON ({one_line(exc)})") from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise ManifestError(f"not a demcal run manifest (format {data.get('format') if isinstance(data, dict) else None!r}, "
                            f"expected {MANIFEST_FORMAT!r})")
    fields = {name for name in RunManifest.__dataclass_fields__}
    required = fields - {"context_hash", "runner", "recorded_at"}
    missing = sorted(required - set(data))
    if missing:
        raise ManifestError(f"missing {', '.join(missing)}")
    try:
        manifest = RunManifest(**{k: v for k, v in data.items() if k in fields})
        _check_types(manifest)
    except (TypeError, ValueError) as exc:
        raise ManifestError(one_line(exc)) from None
    return manifest


def _check_types(m: RunManifest) -> None:
    def number(value: Any, what: str) -> None:
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
            raise ValueError(f"{what} is {value!r}, not a finite number")

    for name, kind in (("run_id", str), ("stage", str), ("host", str), ("engine_version", str)):
        if not isinstance(getattr(m, name), kind) or not getattr(m, name):
            raise ValueError(f"{name} is {getattr(m, name)!r}")
    for name in ("point", "replicate", "seed"):
        value = getattr(m, name)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ValueError(f"{name} is {value!r}, not an integer >= 0")
    if not isinstance(m.params, dict) or not m.params:
        raise ValueError("params is not a table of parameters")
    for key, value in m.params.items():
        number(value, f"params.{key}")
    if not isinstance(m.result, dict) or "angle_deg" not in m.result:
        raise ValueError("result has no angle_deg")
    number(m.result["angle_deg"], "result.angle_deg")
    for name in ("started_at", "finished_at", "wall_time_s"):
        number(getattr(m, name), name)


def run_folders(study_dir: str | Path) -> list[Path]:
    """Every run folder of a study (``runs/STAGE/RUN``), sorted."""
    root = Path(study_dir) / RUNS_DIR
    if not root.is_dir():
        return []
    try:
        return sorted(run for stage in root.iterdir() if stage.is_dir() for run in stage.iterdir() if run.is_dir())
    except OSError:
        return []


def manifest_paths(study_dir: str | Path) -> list[Path]:
    return [folder / MANIFEST_NAME for folder in run_folders(study_dir) if (folder / MANIFEST_NAME).is_file()]
