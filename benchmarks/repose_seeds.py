"""Seed noise of the virtual repose test: run one preset with several seeds, print JSON.

    python benchmarks/repose_seeds.py                      # repose-quick, seeds 0..9
    python benchmarks/repose_seeds.py --config repose-tiny --seeds 0 1 2 --repeat-first
    python benchmarks/repose_seeds.py --set tea_tea_static_friction=1.0 --jobs 2 --save runs/mid

Each run prints one JSON line on stderr as it finishes (and appends it to ``--jsonl``), so a
killed session keeps what it measured; the summary (stdout, JSON) gives, for every response
(the paper's +X/+Y mean ``angle_deg``, the all-round sector mean ``angle_all_round_deg``, the
whole-surface wedge mean ``angle_cone_deg`` and the equal-area cone ``angle_level_deg``), the mean, sample sd over seeds, min, max and
range, the number of unmeasured runs, the median / mean wall time and the median CPU time of a
run; with several piles a run (``rig.n_piles``) also the pooled sd of the piles within a run and
the run sd it predicts for independent piles (``pile_spread``). ``--save DIR``
keeps each seed's final pile (``seed<k>.npz``: positions, radii, body ids) and result JSON,
for re-measuring offline. ``--jobs 2`` runs two seeds at a time (one process each; a run's
wall time is then measured beside the other).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import platform
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np

RESPONSES = ("angle_deg", "angle_all_round_deg", "angle_cone_deg", "angle_level_deg")


def run_one(config: str, overrides: dict, seed: int, save: str | None) -> dict:
    """One repose test; the compact per-run record (and, with ``save``, its pile on disk)."""
    from demcal.rigs.repose import load_repose_config, run_repose_test

    cfg = load_repose_config(config, overrides)
    cpu0 = time.process_time()
    with contextlib.redirect_stdout(sys.stderr):  # Warp prints on stdout; keep it for the JSON
        res = run_repose_test(cfg, seed=seed)
    cpu = time.process_time() - cpu0
    full = res.to_dict()
    m = full["measurement"]
    record = {
        "seed": seed,
        "angle_deg": full["angle_deg"],
        "angle_x_deg": full["angle_x_deg"],
        "angle_y_deg": full["angle_y_deg"],
        "angle_all_round_deg": full["angle_all_round_deg"],
        "angle_all_round_sd_deg": full["angle_all_round_sd_deg"],
        "angle_cone_deg": full.get("angle_cone_deg"),
        "angle_cone_sd_deg": full.get("angle_cone_sd_deg"),
        "angle_level_deg": full.get("angle_level_deg"),
        "n_rejected_sectors": m.get("n_rejected_sectors"),
        "n_rejected_wedges": (m.get("cone") or {}).get("n_rejected_wedges"),
        "n_piles": full.get("n_piles", 1),
        "pile_sd_deg": full.get("pile_sd_deg"),
        # each pile's own readings (several piles): the within-run spread and the run sd it predicts
        "piles": {name: [p.get(name) for p in full.get("piles", [])] for name in RESPONSES},
        "pile_height_mm": None if m.get("pile_height_m") is None else round(1e3 * m["pile_height_m"], 2),
        "n_particles": res.n_particles,
        "n_bodies": res.n_bodies,
        "lost_spheres": res.lost_spheres,
        "broken_bonds": res.broken_bonds,
        "wall_time_s": round(res.wall_time_s, 2),
        # CPU seconds of this process: the run's cost even when other processes share the core
        "cpu_time_s": round(cpu, 2),
        "phase_wall_times_s": full["phase_wall_times_s"],
        "phase_times_s": full["phase_times_s"],
        "simulated_time_s": round(res.simulated_time_s, 4),
        "step_count": res.step_count,
    }
    if save:
        out = Path(save)
        out.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(out / f"seed{seed}.npz", positions=res.final_positions, radii=res.final_radii,
                            body_ids=res.final_body_ids)
        (out / f"seed{seed}.json").write_text(json.dumps(full))
    return record


def spread(values: list) -> dict:
    """Mean, sample sd, min, max, range over the finite values, and how many were not."""
    v = np.array([np.nan if x is None else x for x in values], dtype=float)
    ok = v[np.isfinite(v)]
    return {
        "n": int(ok.size),
        "n_unmeasured": int(v.size - ok.size),
        "mean_deg": float(ok.mean()) if ok.size else None,
        "sd_deg": float(ok.std(ddof=1)) if ok.size > 1 else None,
        "min_deg": float(ok.min()) if ok.size else None,
        "max_deg": float(ok.max()) if ok.size else None,
        "range_deg": float(ok.max() - ok.min()) if ok.size else None,
    }


def pile_spread(runs: list[dict]) -> dict | None:
    """Several piles a run: per response, the pooled sd of the piles within a run (sqrt of the mean
    within-run variance) and the sd of a run's mean it predicts for independent piles (/ sqrt(n))."""
    per_run = [r["piles"] for r in runs if r.get("piles") and len(next(iter(r["piles"].values()), [])) > 1]
    if not per_run:
        return None
    out = {}
    for name in RESPONSES:
        variances, sizes = [], []
        for piles in per_run:
            v = np.array([np.nan if x is None else x for x in piles.get(name, [])], dtype=float)
            v = v[np.isfinite(v)]
            if v.size > 1:
                variances.append(float(v.var(ddof=1)))
                sizes.append(v.size)
        if variances:
            pooled = math.sqrt(float(np.mean(variances)))
            out[name] = {"within_run_sd_deg": pooled, "predicted_run_sd_deg": pooled / math.sqrt(float(np.mean(sizes))),
                         "runs": len(variances)}
    return {"piles_per_run": sorted({len(next(iter(p.values()))) for p in per_run}), "responses": out}


def main() -> None:
    from demcal.rigs.repose_config import parse_override_pairs

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--config", default="repose-quick")
    ap.add_argument("--seeds", type=int, nargs="+", default=list(range(10)))
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--repeat-first", action="store_true", help="rerun the first seed: it must repeat exactly")
    ap.add_argument("--jobs", type=int, default=1, help="runs at a time (one process each)")
    ap.add_argument("--save", default=None, help="folder for each seed's final pile and result JSON")
    ap.add_argument("--jsonl", default=None, help="append each run's JSON line to this file")
    ap.add_argument("--summarize", default=None, metavar="JSONL",
                    help="run nothing: summarise the lines of an earlier --jsonl file (those of --design, "
                         "or of --config and --set, for --seeds)")
    ap.add_argument("--design", default=None, help="with --summarize: the lines with this 'design' name")
    args = ap.parse_args()
    overrides = parse_override_pairs(args.overrides)
    seeds = list(args.seeds) + ([args.seeds[0]] if args.repeat_first else [])
    t0 = time.perf_counter()
    runs: list[dict] = []
    if args.summarize:
        for line in Path(args.summarize).read_text().splitlines():
            rec = json.loads(line)
            same = (rec.get("design") == args.design) if args.design else (
                rec.get("config") == args.config and sorted(rec.get("overrides", [])) == sorted(args.overrides))
            if same and rec.get("seed") in args.seeds and "error" not in rec:
                runs.append(rec)
        if not runs:
            raise SystemExit(f"no runs of that design/config for seeds {args.seeds} in {args.summarize}")
        seeds = []

    def done(record: dict) -> None:
        record = {"config": args.config, "overrides": args.overrides, **record}
        runs.append(record)
        line = json.dumps(record)
        print(line, file=sys.stderr, flush=True)
        if args.jsonl:
            with open(args.jsonl, "a") as fh:
                fh.write(line + "\n")

    if not seeds:
        pass
    elif args.jobs <= 1:
        for seed in seeds:
            done(run_one(args.config, overrides, seed, args.save))
    else:
        with ProcessPoolExecutor(max_workers=args.jobs, mp_context=get_context("spawn")) as pool:
            futures = [pool.submit(run_one, args.config, overrides, s, args.save) for s in seeds]
            for fut in as_completed(futures):
                done(fut.result())
    order = {s: i for i, s in enumerate(args.seeds)}
    distinct = sorted((r for r in runs if r["seed"] in order), key=lambda r: order[r["seed"]])
    distinct = list({r["seed"]: r for r in distinct}.values())
    walls = [r["wall_time_s"] for r in distinct]
    cpus = [r["cpu_time_s"] for r in distinct if r.get("cpu_time_s") is not None]
    out = {
        "config": args.config,
        "overrides": args.overrides,
        "seeds": args.seeds,
        "jobs": args.jobs,
        "machine": platform.processor() or platform.machine(),
        "responses": {name: spread([r.get(name) for r in distinct]) for name in RESPONSES},
        "per_seed": {name: [r.get(name) for r in distinct] for name in RESPONSES},
        "n_bodies": sorted({r["n_bodies"] for r in distinct}),
        "n_particles_range": [min(r["n_particles"] for r in distinct), max(r["n_particles"] for r in distinct)],
        "lost_spheres_max": max(r["lost_spheres"] for r in distinct),
        "wall_time_median_s": float(statistics.median(walls)),
        "wall_time_mean_s": float(np.mean(walls)),
        "wall_time_range_s": [min(walls), max(walls)],
        "cpu_time_median_s": float(statistics.median(cpus)) if cpus else None,
        "cpu_time_range_s": [min(cpus), max(cpus)] if cpus else None,
        "pile_spread": pile_spread(distinct),
        "total_wall_time_s": round(time.perf_counter() - t0, 1),
    }
    if args.summarize:
        out["summarized_from"] = args.summarize
        out["design"] = args.design
    if args.repeat_first:
        first = [r for r in runs if r["seed"] == args.seeds[0]]
        a, b = first[0]["angle_all_round_deg"], first[-1]["angle_all_round_deg"]
        out["first_seed_repeats_exactly"] = len(first) == 2 and a == b and not (a is None or math.isnan(a))
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
