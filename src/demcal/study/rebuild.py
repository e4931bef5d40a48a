"""`demcal study rebuild DIR`: a fresh store from the run folders' manifests.

Each finished run leaves ``manifest.json`` in its folder (demcal.study.manifest). Rebuilding reads
them all, checks each against its folder (stage, point, replicate, run id; the run id re-derived
from the recorded simulation context), writes a new store beside the damaged one, keeps the damaged
file as ``study.sqlite.damaged-TIME`` (with its write-ahead log, if any) and puts the new store in
its place. The next ``demcal calibrate`` with the study's config finds every recovered run finished
and repeats none; it recomputes the stage records (analyses, decisions) from them.

What a rebuild cannot recover, and says so: runs whose folder holds no manifest (they are run
again), failed and queued runs (queued again anyway), the stage records and the study's settings
(recomputed and rewritten by the next ``calibrate``), and attempt counts (set to 1).
"""

from __future__ import annotations

import datetime as _dt
import json
import os
import time
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path

from demcal.errors import DemcalError
from demcal.study import lock as study_lock
from demcal.study.manifest import MANIFEST_NAME, ManifestError, RunManifest, read_run_manifest, run_folders
from demcal.study.plain import jsonable
from demcal.study.store import STORE_NAME, StoreDamaged, check_store, create_store_file


@dataclass
class RebuildReport:
    study_dir: Path
    store: Path
    recovered: dict[str, int]                      # stage -> runs recovered
    without_manifest: list[str]                    # run folders (relative) that hold no manifest
    rejected: list[tuple[str, str]]                # (manifest, reason)
    kept_as: Path | None                           # the damaged (or replaced) store, kept
    damage: str | None                             # why the old store was refused, if it was
    notes: list[str] = field(default_factory=list)

    @property
    def n_recovered(self) -> int:
        return sum(self.recovered.values())

    def lines(self) -> list[str]:
        out = []
        if self.damage:
            out.append(f"old store: {self.damage}")
        per_stage = ", ".join(f"{stage} {n}" for stage, n in self.recovered.items()) or "none"
        out.append(f"recovered {self.n_recovered} finished run(s) from their manifests ({per_stage})")
        if self.without_manifest:
            shown = ", ".join(self.without_manifest[:5]) + (" ..." if len(self.without_manifest) > 5 else "")
            out.append(f"lost: {len(self.without_manifest)} run folder(s) hold no manifest (unfinished, or "
                       f"finished before the store could record them); they will be run again: {shown}")
        for manifest, reason in self.rejected[:5]:
            out.append(f"lost: {manifest} not used ({reason}); that run will be run again")
        if len(self.rejected) > 5:
            out.append(f"lost: {len(self.rejected) - 5} more manifest(s) not used")
        out.extend(self.notes)
        if self.kept_as is not None:
            out.append(f"the old store is kept as {self.kept_as}")
        out.append(f"new store: {self.store}; run the same `demcal calibrate CONFIG --dir {self.study_dir}` to "
                   "resume (no recovered run is repeated)")
        return out


def rebuild_store(study_dir: str | Path, *, force: bool = False) -> RebuildReport:
    """Recover the store of ``study_dir`` from its run manifests (see the module doc)."""
    study_dir = Path(study_dir)
    if not study_dir.is_dir():
        raise DemcalError(f"{study_dir} is not a folder; give the --dir of a `demcal calibrate` run", field="DIR")
    path = study_dir / STORE_NAME
    if not path.exists() and not run_folders(study_dir):
        raise DemcalError(f"{study_dir} holds no study ({STORE_NAME} and runs/ missing); give the --dir of a "
                          "`demcal calibrate` run", field="DIR")
    with study_lock.acquire(study_dir, field="DIR"):
        damage = None
        try:
            intact = check_store(study_dir)
        except StoreDamaged as exc:
            intact, damage = False, str(exc).split("; ")[0]
        if intact and not force:
            raise DemcalError(f"{path} is intact, so there is nothing to rebuild (a rebuild would drop its stage "
                              "records); see `demcal study status`, or add --force to rebuild it from the run "
                              "manifests anyway (the current store is kept)", field="DIR")
        manifests, without, rejected = collect_manifests(study_dir)
        stamp = _dt.datetime.now().strftime("%Y%m%d-%H%M%S")
        fresh = study_dir / f".{STORE_NAME}.rebuilding-{os.getpid()}"
        _remove_store_files(fresh)
        try:
            _write_store(fresh, manifests, without, rejected, damage)
            leftovers = [Path(f"{path}{suffix}") for suffix in ("", "-wal", "-shm")]
            kept = _set_aside(path, "replaced" if intact else "damaged", stamp) if any(
                p.exists() for p in leftovers) else None
            os.replace(fresh, path)
        except BaseException:
            _remove_store_files(fresh)
            raise
    report = RebuildReport(study_dir, path, dict(sorted(Counter(m.stage for m in manifests).items(),
                                                        key=lambda kv: _stage_order(kv[0]))),
                           without, rejected, kept, damage)
    report.notes.append("not recovered: the stage records (analyses, decisions) and the study's settings, which the "
                        "next `demcal calibrate` recomputes from the runs; failed or queued runs (queued again); "
                        "attempt counts (set to 1)")
    return report


def collect_manifests(study_dir: Path) -> tuple[list[RunManifest], list[str], list[tuple[str, str]]]:
    """(usable manifests, run folders without one, rejected manifests with the reason)."""
    usable: dict[str, RunManifest] = {}
    without: list[str] = []
    rejected: list[tuple[str, str]] = []
    for folder in run_folders(study_dir):
        relative = str(folder.relative_to(study_dir))
        path = folder / MANIFEST_NAME
        if not path.is_file():
            without.append(relative)
            continue
        try:
            manifest = read_run_manifest(path)
            _check_against_folder(manifest, folder)
        except ManifestError as exc:
            rejected.append((str(path.relative_to(study_dir)), str(exc)))
            continue
        previous = usable.get(manifest.run_id)
        if previous is None or manifest.finished_at > previous.finished_at:
            usable[manifest.run_id] = manifest
    return sorted(usable.values(), key=lambda m: (m.finished_at, m.run_id)), without, rejected


def _check_against_folder(m: RunManifest, folder: Path) -> None:
    from demcal.study.stages import run_identity

    expected = f"p{m.point:03d}-r{m.replicate}-{m.run_id[:8]}"
    if folder.name != expected or folder.parent.name != m.stage:
        raise ManifestError(f"it describes {m.stage}/{expected}, not the folder it is in")
    if m.context_hash is not None and run_identity(m.context_hash, m.stage, m.point, m.replicate, m.params,
                                                   m.seed) != m.run_id:
        raise ManifestError("its run id does not match its stage, point, parameters and seed (edited?)")


def _write_store(path: Path, manifests: list[RunManifest], without: list[str], rejected: list[tuple[str, str]],
                 damage: str | None) -> None:
    from demcal.study.stages import param_hash

    conn = create_store_file(path)
    try:
        conn.execute("BEGIN IMMEDIATE")
        for m in manifests:
            out_dir = f"runs/{m.stage}/p{m.point:03d}-r{m.replicate}-{m.run_id[:8]}"
            conn.execute(
                """INSERT INTO runs (run_id, stage, point, replicate, param_hash, params_json, seed, status,
                                     result_json, attempts, executions, queued_at, started_at, finished_at,
                                     wall_time_s, engine_version, host, out_dir)
                   VALUES (?, ?, ?, ?, ?, ?, ?, 'finished', ?, 1, 1, ?, ?, ?, ?, ?, ?, ?)""",
                (m.run_id, m.stage, m.point, m.replicate, param_hash(m.params), json.dumps(m.params, sort_keys=True),
                 m.seed, json.dumps(m.result, sort_keys=True), m.started_at, m.started_at, m.finished_at,
                 m.wall_time_s, m.engine_version, m.host, out_dir))
        record = {"at": time.time(), "runs_recovered": len(manifests), "folders_without_manifest": len(without),
                  "manifests_rejected": len(rejected), "old_store": damage or "replaced (--force)"}
        for key, value in (("status", "rebuilt"), ("rebuilt", record)):
            conn.execute("INSERT INTO meta (key, value_json) VALUES (?, ?)",
                         (key, json.dumps(jsonable(value), sort_keys=True)))
        conn.execute("COMMIT")
    finally:
        conn.close()


def _set_aside(path: Path, why: str, stamp: str) -> Path:
    """Rename the old store (and its -wal/-shm, which belong to it) to STORE.why-STAMP."""
    kept = path.with_name(f"{path.name}.{why}-{stamp}")
    n = 1
    while kept.exists():
        n += 1
        kept = path.with_name(f"{path.name}.{why}-{stamp}-{n}")
    for suffix in ("-wal", "-shm"):  # a log left beside the new store would be replayed into it
        side = Path(f"{path}{suffix}")
        if side.exists():
            os.replace(side, Path(f"{kept}{suffix}"))
    if path.exists():
        os.replace(path, kept)
    return kept


def _remove_store_files(path: Path) -> None:
    for suffix in ("", "-journal", "-wal", "-shm"):
        Path(f"{path}{suffix}").unlink(missing_ok=True)


def _stage_order(stage: str) -> int:
    from demcal.study.stages import STAGES

    return STAGES.index(stage) if stage in STAGES else len(STAGES)
