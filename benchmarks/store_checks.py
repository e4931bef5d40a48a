#!/usr/bin/env python
"""What the study store's open checks catch, and what they cost (issue 12).

1. Damage detection: a finished planted study (39 runs, the analytic runner) is damaged many ways at
   seeded random places -- a random 256-byte block, a random 4096-byte page, one flipped bit -- and
   each copy is opened as `demcal study status` opens it (StudyStore(dir, read_only=True)). Every
   trial is one of: detected (StoreDamaged), harmless (not detected, and every row reads back equal
   to the original: the damage fell on free space), or silent (not detected, and some value changed).
2. Cost: the time of a read-only open (quick_check + every row) and of a writer's check
   (integrity_check + every row) for stores of 39 and 5000 runs.

    python benchmarks/store_checks.py [--trials N]

Prints one JSON document.
"""

from __future__ import annotations

import argparse
import json
import platform
import random
import shutil
import sqlite3
import sys
import tempfile
import time
from contextlib import closing
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "study"))


def planted_study(directory: Path) -> Path:
    from study_helpers import study_dict

    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    run_study(parse_study_config(study_dict()), directory, inline=True, report=False)
    return directory


def dump(study: Path):
    """Every row of the store as the code reads it, or None when the store is refused."""
    from demcal.study.store import StoreDamaged, StudyStore

    try:
        with StudyStore(study, read_only=True) as store:
            return [store.runs(), store.stages(), list(store.iter_meta())]
    except StoreDamaged:
        return None


def damage(data: bytes, kind: str, rng: random.Random) -> bytes:
    b = bytearray(data)
    if kind == "block-256":
        at = rng.randrange(len(b) - 256)
        b[at:at + 256] = bytes(rng.randrange(256) for _ in range(256))
    elif kind == "page-4096":
        page = rng.randrange(len(b) // 4096)
        b[page * 4096:(page + 1) * 4096] = bytes(rng.randrange(256) for _ in range(4096))
    elif kind == "bit-flip":
        b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
    return bytes(b)


def detection(study: Path, trials: int, work: Path) -> dict:
    from demcal.study.store import STORE_NAME

    original_rows = dump(study)
    data = (study / STORE_NAME).read_bytes()
    out = {}
    for kind in ("block-256", "page-4096", "bit-flip"):
        rng = random.Random(12)
        tally = {"trials": trials, "detected": 0, "harmless": 0, "silent": 0}
        for i in range(trials):
            copy = work / f"{kind}-{i}"
            copy.mkdir()
            (copy / STORE_NAME).write_bytes(damage(data, kind, rng))
            rows = dump(copy)
            tally["detected" if rows is None else "harmless" if rows == original_rows else "silent"] += 1
            shutil.rmtree(copy)
        out[kind] = tally
    return out


def big_store(directory: Path, runs: int) -> Path:
    from demcal.study.store import StudyStore

    with StudyStore(directory) as store:
        for i in range(runs):
            run_id = f"{i:032x}"
            store.mark_queued(run_id, stage="screening", point=i, replicate=0, param_hash="0" * 64,
                              params={f"p{j}": 0.1 * j + i for j in range(6)}, seed=i, out_dir=f"runs/x/{i}")
            store.record_finished(run_id, result={"angle_deg": 30.0 + i % 7, "angle_x_deg": 31.0, "pictures": []},
                                  started_at=i, finished_at=i + 1.0, wall_time_s=1.0, engine_version="e", host="h")
    return directory


def cost(study: Path) -> dict:
    from demcal.study.store import STORE_NAME, StudyStore, check_store
    from demcal.study.lock import acquire

    def best_of(call, n=5) -> float:
        times = []
        for _ in range(n):
            start = time.perf_counter()
            call()
            times.append(time.perf_counter() - start)
        return min(times)

    with closing(sqlite3.connect(study / STORE_NAME)) as conn:
        runs = conn.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    read_only = best_of(lambda: StudyStore(study, read_only=True).close())

    def writer_check():
        with acquire(study):
            check_store(study)

    return {"runs": runs, "bytes": (study / STORE_NAME).stat().st_size,
            "read_only_open_s": round(read_only, 5), "writer_check_s": round(best_of(writer_check), 5)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--trials", type=int, default=200, help="damaged copies per kind (default 200)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="demcal-store-checks-") as tmp:
        tmp = Path(tmp)
        study = planted_study(tmp / "planted")
        result = {
            "benchmark": "store_checks",
            "sqlite": sqlite3.sqlite_version,
            "machine": platform.platform(),
            "detection": detection(study, args.trials, tmp),
            "cost": [cost(study), cost(big_store(tmp / "big", 5000))],
        }
    print(json.dumps(result, indent=2))


if __name__ == "__main__":
    main()
