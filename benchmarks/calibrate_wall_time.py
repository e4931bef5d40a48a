#!/usr/bin/env python
"""Wall time of the embedded default study: `demcal calibrate` with no arguments (issue 6).

Runs the README's main command (examples/tea-quick.toml, shipped as package data) in a
subprocess in a fresh study directory, times it, then reads the study's SQLite store and
prints one JSON document: total wall time, runs per stage (finished / failed), the mean
and max wall time of one run, the strategy, the significant factors, the response-surface model
and R² (paper) or the surrogate's stop, seed sd and posterior sd, the calibrated parameter set,
the verification (runs, margin, mean, 95 % CI, TOST p and decision, t-test p, verified), and the
machine.

    python benchmarks/calibrate_wall_time.py [--dir DIR] [--workers N] [-- extra calibrate args]

Issue 10's target: verified in under 20 minutes on this 2-core machine (40 while the quick
preset's seed sd stays above 2.5 deg); a benchmark, not a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dir", type=Path, default=None, help="study directory (default: a fresh temporary one)")
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--keep", action="store_true", help="keep the temporary study directory")
    ap.add_argument("extra", nargs="*", help="more arguments for demcal calibrate (after --)")
    a = ap.parse_args()
    study_dir = a.dir or Path(tempfile.mkdtemp(prefix="demcal-calibrate-")) / "study"
    demcal = shutil.which("demcal") or str(Path(sys.executable).with_name("demcal"))
    cmd = [demcal, "calibrate", "--dir", str(study_dir), "--quiet"]
    if a.workers:
        cmd += ["--workers", str(a.workers)]
    cmd += a.extra
    load_before = os.getloadavg()[0]
    t0 = time.perf_counter()
    proc = subprocess.run(cmd, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    out: dict = {"command": " ".join(cmd[1:]), "exit_code": proc.returncode, "wall_time_s": round(wall, 1),
                 "wall_time_min": round(wall / 60, 2), "target_min": 20.0, "meets_target": wall < 20 * 60,
                 "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                             "load_average_1min_before": load_before, "load_average_1min_after": os.getloadavg()[0]},
                 "stderr_tail": proc.stderr.strip().splitlines()[-12:]}
    if (study_dir / "study.sqlite").exists() or any(study_dir.glob("*.sqlite")):
        from demcal.study.store import StudyStore

        with StudyStore(study_dir) as store:
            runs = store.runs()
            out["runs"] = store.counts()
            times = [r.wall_time_s for r in runs if r.status == "finished" and r.wall_time_s]
            out["run_wall_time_s"] = {"mean": round(sum(times) / len(times), 1), "max": round(max(times), 1),
                                      "n": len(times)} if times else None
            out["failed_errors"] = [f"{r.stage} p{r.point}: {(r.error or '').splitlines()[0][:160]}"
                                    for r in runs if r.status == "failed"]
            stages = {s["name"]: s for s in store.stages()}
            out["strategy"] = store.meta("strategy", "paper")
        if "box_behnken" in stages:
            analysis = stages["box_behnken"]["analysis"]
            out["surface"] = {"model": analysis.get("model"), "r2": analysis.get("fit", {}).get("r2"),
                              "model_p": analysis.get("model_p")}
        if "surrogate" in stages:
            result = stages["surrogate"].get("result") or {}
            out["surrogate"] = {k: result.get(k) for k in ("stop", "seed_sd_deg", "posterior_sd_deg", "predicted_deg",
                                                           "probability", "margin_deg", "runs_used", "contour_ranges")}
            out["surrogate"]["stop_reason"] = next((d["reason"] for d in stages["surrogate"]["decisions"]
                                                    if d["what"] == "stop"), None)
        if "verification" in stages:
            v = stages["verification"]
            tost = v.get("equivalence") or {}
            out["verification"] = {"n": len(v["values_deg"]), "margin_deg": v.get("margin_deg"),
                                   "mean_deg": tost.get("mean"), "ci95_deg": tost.get("ci95"),
                                   "tost_p": tost.get("p"), "tost_decision": tost.get("decision"),
                                   "t_test_p": v["test"].get("p"), "decided_by": v.get("decided_by"),
                                   "verified": v.get("verified")}
        result = study_dir / "result.json"
        if result.exists():
            out["result"] = json.loads(result.read_text())  # significant, calibrated, verification
    out["study_dir"] = str(study_dir)
    print(json.dumps(out, indent=2, default=str))
    if a.dir is None and not a.keep:
        shutil.rmtree(study_dir.parent, ignore_errors=True)


if __name__ == "__main__":
    main()
