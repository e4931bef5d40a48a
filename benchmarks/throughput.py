#!/usr/bin/env python
"""Throughput of the demcal DEM engine: a bed of N spheres settling in a box.

The case (issue 3): spheres of radius 1 mm with the repose test's materials (fresh tea:
density 851.4 kg/m^3, shear modulus 3.3 MPa, Poisson 0.4; PVC walls: 1200 kg/m^3, 18 GPa,
0.45), Hertz-Mindlin (no slip) with EDEM's constant-torque rolling friction; tea-tea
restitution 0.0501 (LIGGGHTS needs e > 0.05 strictly; the same value is used on both
sides), static friction 0.9, rolling friction 0.1; tea-PVC 0.1 / 0.7 / 0.03 (the middle
of the seed paper's Table 2 ranges). Time step 1e-5 s (about 19 % of the Rayleigh step).

The spheres start at rest in touching vertical columns on a jittered square grid
(spacing 2.02 R, sideways jitter +-0.005 R) in an open-top box whose footprint grows
with N (bed height ~ 0.6 x width): the bed carries its weight from the first step, the
columns buckle and the bed collapses and settles under gravity.
Each N runs in its own subprocess so its peak memory (ru_maxrss) is its own; the first
``--warmup`` steps (kernel compile, first neighbour build) are not timed.

    python benchmarks/throughput.py --sizes 10000 50000 200000 --steps 1000 --device cpu
    python benchmarks/throughput.py --baseline-src ../engine-base/src --repeats 3   # old vs new, one run

prints one JSON document: per N the particle-steps per second (wall clock, and per CPU
second of the process: on a shared machine the latter counts only the time the benchmark
ran), the time per particle-step, contacts per particle at the end (sphere-sphere overlaps counted from the
final positions with a k-d tree, wall contacts separately), peak RSS and the Python-side
tracemalloc peak; and the growth of the time per particle-step from the smallest to the
largest N (target < 30 %).

Beside each plain bed, by default, a bed of bonded leaves with about the same number of
spheres (issue 4): ``round(N / 202)`` coarse one-bud-two-leaves templates (r = 1 mm, 202
spheres and 534 Bonding V2 parallel bonds each) stacked flat in an open-top box and falling
onto each other (``benchmarks/bonded_throughput.py`` builds it), same materials and dt;
``bonded_over_plain_rate`` is its particle-steps per second over the plain bed's, both
measured in this invocation. ``--no-bonded`` skips it.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import platform
import resource
import subprocess
import sys
import time
import tracemalloc
from dataclasses import dataclass

import numpy as np

try:  # keep Warp's start-up banner off stdout (the JSON goes there)
    import warp

    warp.config.quiet = True
except ImportError:  # pragma: no cover
    pass

RADIUS = 1e-3
DT = 1e-5
LATTICE_SPACING_FACTOR = 2.02  # horizontal grid spacing / radius
JITTER_FACTOR = 0.005          # random offset of each sphere / radius
TEA = dict(name="tea", density=851.4, shear_modulus=3.3e6, poisson_ratio=0.4)
PVC = dict(name="pvc", density=1200.0, shear_modulus=1.8e10, poisson_ratio=0.45)
TEA_TEA = dict(restitution=0.0501, static_friction=0.9, rolling_friction=0.1)
TEA_PVC = dict(restitution=0.1, static_friction=0.7, rolling_friction=0.03)
GRAVITY = 9.81


@dataclass(frozen=True)
class Bed:
    """Initial state of the benchmark bed: positions (N,3) m, the box (lower, upper) m."""

    positions: np.ndarray
    radius: float
    box_lower: np.ndarray
    box_upper: np.ndarray

    @property
    def n(self) -> int:
        return int(self.positions.shape[0])


def lattice_shape(n: int) -> tuple[int, int, int]:
    """Columns nx = ny and layers nz with nx*ny*nz >= n and nz ~ 0.6 nx."""
    nx = max(2, int(math.ceil((n / 0.6) ** (1.0 / 3.0))))
    nz = max(1, int(math.ceil(n / (nx * nx))))
    return nx, nx, nz


def make_bed(n: int, seed: int = 10007) -> Bed:
    """n spheres in touching vertical columns (spacing 2 R) on a jittered square grid (spacing 2.02 R).

    The bottom layer touches the base, every sphere touches the one below (to within the
    jitter), so the bed carries its weight from the first step; the +-0.005 R sideways
    jitter makes the columns buckle, so the bed collapses and settles into a random packing.
    """
    rng = np.random.default_rng(seed)
    nx, ny, nz = lattice_shape(n)
    a = LATTICE_SPACING_FACTOR * RADIUS
    ii, jj, kk = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    grid = np.column_stack([ii.ravel(order="F"), jj.ravel(order="F"), kk.ravel(order="F")])[:n]
    pos = np.empty((n, 3))
    pos[:, :2] = (grid[:, :2] + 0.5) * a + rng.uniform(-JITTER_FACTOR, JITTER_FACTOR, size=(n, 2)) * RADIUS
    pos[:, 2] = RADIUS * (1.0 + 1e-6) + grid[:, 2] * 2.0 * RADIUS * (1.0 + 1e-6)
    lower = np.array([0.0, 0.0, 0.0])
    upper = np.array([nx * a, ny * a, nz * 2.0 * RADIUS + 4 * RADIUS])
    return Bed(pos, RADIUS, lower, upper)


def open_box_mesh(lower: np.ndarray, upper: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Base and four side walls of an axis-aligned box, no lid; normals point inwards."""
    x0, y0, z0 = lower
    x1, y1, z1 = upper
    v = np.array([[x0, y0, z0], [x1, y0, z0], [x1, y1, z0], [x0, y1, z0],
                  [x0, y0, z1], [x1, y0, z1], [x1, y1, z1], [x0, y1, z1]])
    f = np.array([[0, 2, 1], [0, 3, 2],            # base
                  [0, 1, 5], [0, 5, 4],            # y = y0
                  [1, 2, 6], [1, 6, 5],            # x = x1
                  [2, 3, 7], [2, 7, 6],            # y = y1
                  [3, 0, 4], [3, 4, 7]])           # x = x0
    return v, f


def count_contacts(positions: np.ndarray, radius: float, lower: np.ndarray, upper: np.ndarray) -> dict:
    """Sphere-sphere overlaps (distance < 2R) and sphere-wall overlaps of equal spheres in the box."""
    from scipy.spatial import cKDTree

    pairs = cKDTree(positions).query_pairs(2.0 * radius, output_type="ndarray")
    wall = int(np.count_nonzero(positions[:, 2] - lower[2] < radius)
               + np.count_nonzero(positions[:, 0] - lower[0] < radius)
               + np.count_nonzero(upper[0] - positions[:, 0] < radius)
               + np.count_nonzero(positions[:, 1] - lower[1] < radius)
               + np.count_nonzero(upper[1] - positions[:, 1] < radius))
    n = positions.shape[0]
    return {"sphere_sphere_contacts": int(pairs.shape[0]), "sphere_wall_contacts": wall,
            # each pair contact touches two spheres
            "contacts_per_particle": (2.0 * pairs.shape[0] + wall) / n}


def build_simulation(bed: Bed, device: str, **sim_kw):
    """The engine holding the bed (``sim_kw``: further Simulation options, e.g. use_cuda_graph)."""
    from demcal.dem import Interaction, Material, ModelBuilder, Simulation

    b = ModelBuilder(gravity=(0.0, 0.0, -GRAVITY))
    b.add_material(Material(**TEA))
    b.add_material(Material(**PVC))
    b.set_interaction("tea", "tea", Interaction(**TEA_TEA))
    b.set_interaction("tea", "pvc", Interaction(**TEA_PVC))
    b.add_spheres(bed.positions, np.full(bed.n, bed.radius), material="tea")
    v, f = open_box_mesh(bed.box_lower, bed.box_upper)
    b.add_wall("box", v, f, "pvc")
    margin = 4 * bed.radius
    b.set_domain(bed.box_lower - margin, bed.box_upper + margin)
    return Simulation(b.finalize(device=device), dt=DT, seed=0, **sim_kw)


def run_one(n: int, steps: int, warmup: int, device: str) -> dict:
    """Time `steps` steps of the bed with n spheres in this process."""
    tracemalloc.start()
    bed = make_bed(n)
    t0 = time.perf_counter()
    sim = build_simulation(bed, device)
    t_build = time.perf_counter() - t0
    t0 = time.perf_counter()
    sim.step(warmup)
    _ = sim.positions()        # synchronise
    t_warm = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    sim.step(steps)
    pos = np.asarray(sim.positions(), dtype=np.float64)   # synchronises the device
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    _, py_peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    # ru_maxrss is in KiB on Linux
    rss_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    contacts = count_contacts(pos, bed.radius, bed.box_lower, bed.box_upper)
    return {
        "engine": "demcal", "device": device, "n_spheres": n, "n_active_end": int(sim.n_active),
        "steps": steps, "warmup_steps": warmup, "dt_s": sim.dt, "simulated_time_s": (steps + warmup) * sim.dt,
        "wall_time_s": wall, "build_time_s": t_build, "warmup_time_s": t_warm,
        "particle_steps_per_s": n * steps / wall, "time_per_particle_step_s": wall / (n * steps),
        "cpu_time_s": cpu, "particle_steps_per_cpu_s": n * steps / cpu,
        **contacts, "peak_rss_bytes": int(rss_peak), "peak_python_heap_bytes": int(py_peak),
        "max_speed_end_m_s": float(sim.max_speed()),
    }


LEAF_SPHERES = 202  # coarse (r = 1 mm) one-bud-two-leaves template


def run_one_bonded(n: int, steps: int, warmup: int, device: str) -> dict:
    """Time `steps` steps of a bed of bonded leaves with about n spheres in this process."""
    import bonded_throughput

    n_leaves = max(1, round(n / LEAF_SPHERES))
    t0 = time.perf_counter()
    sim, _ = bonded_throughput.build_leaf_bed(n_leaves, "one_bud_two_leaves", 1e-3, device)
    t_build = time.perf_counter() - t0
    wall, rate, cpu, cpu_rate = bonded_throughput.timed_cpu(sim, steps, warmup)
    rss_peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
    return {
        "engine": "demcal", "case": "bonded leaf bed", "device": device, "n_leaves": n_leaves,
        "n_spheres": int(sim.n_active), "n_bonds": int(sim.bond_count()), "broken_bonds": int(sim.broken_bond_count()),
        "steps": steps, "warmup_steps": warmup, "dt_s": sim.dt, "wall_time_s": wall, "build_time_s": t_build,
        "particle_steps_per_s": rate, "time_per_particle_step_s": 1.0 / rate, "cpu_time_s": cpu,
        "particle_steps_per_cpu_s": cpu_rate, "skin_factor": getattr(sim, "skin_factor", None),
        "neighbour_builds": sim.lists.builds,
        "peak_rss_bytes": int(rss_peak),
    }


def run_in_subprocess(n: int, steps: int, warmup: int, device: str, bonded: bool = False,
                      src: str | None = None) -> dict:
    """One bed in a fresh process; ``src``: the demcal sources to run (another checkout's ``src``)."""
    cmd = [sys.executable, os.path.abspath(__file__), "--worker", str(n), "--steps", str(steps),
           "--warmup", str(warmup), "--device", device] + (["--worker-bonded"] if bonded else [])
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [src, os.environ.get("PYTHONPATH")])))
    out = subprocess.run(cmd, check=True, capture_output=True, text=True, env=env if src else None)
    return json.loads(out.stdout.strip().splitlines()[-1])


def compare_with_baseline(args) -> dict:
    """This tree and a baseline checkout, alternately, ``--repeats`` times per size and case."""
    rows = []
    for n in args.sizes:
        steps = args.steps_large if (args.steps_large and n >= 100_000) else args.steps
        for bonded in ((False,) if args.no_bonded else (False, True)):
            runs = {"this": [], "baseline": []}
            for _ in range(args.repeats):
                runs["this"].append(run_in_subprocess(n, steps, args.warmup, args.device, bonded))
                runs["baseline"].append(run_in_subprocess(n, steps, args.warmup, args.device, bonded,
                                                          src=args.baseline_src))
            row = {"n_spheres": n, "case": "bonded leaf bed" if bonded else "plain bed", "steps": steps}
            for tree, rs in runs.items():
                for key in ("particle_steps_per_s", "particle_steps_per_cpu_s"):
                    vals = [r[key] for r in rs]
                    row[f"{tree}_{key}_all"] = vals
                    row[f"{tree}_{key}_median"] = float(np.median(vals))
            for key in ("particle_steps_per_s", "particle_steps_per_cpu_s"):
                row[f"ratio_of_medians_{key}"] = row[f"this_{key}_median"] / row[f"baseline_{key}_median"]
            rows.append(row)
            print(f"# N={n} {row['case']}: this {row['this_particle_steps_per_cpu_s_median'] / 1e6:.2f}, baseline "
                  f"{row['baseline_particle_steps_per_cpu_s_median'] / 1e6:.2f} M per CPU second (ratio "
                  f"{row['ratio_of_medians_particle_steps_per_cpu_s']:.3f}); wall ratio "
                  f"{row['ratio_of_medians_particle_steps_per_s']:.3f}", file=sys.stderr)
    for n in args.sizes:   # bonded over plain, per tree, in CPU time
        pair = [r for r in rows if r["n_spheres"] == n]
        if len(pair) == 2:
            for tree in ("this", "baseline"):
                pair[1][f"{tree}_bonded_over_plain_cpu_rate"] = (pair[1][f"{tree}_particle_steps_per_cpu_s_median"]
                                                                / pair[0][f"{tree}_particle_steps_per_cpu_s_median"])
    return {"benchmark": "demcal settling bed, this tree vs a baseline", "baseline_src": args.baseline_src,
            "repeats": args.repeats, "machine": machine_info(), "results": rows}


def growth(results: list[dict]) -> dict | None:
    """Relative growth of the time per particle-step from the smallest to the largest N."""
    if len(results) < 2:
        return None
    lo = min(results, key=lambda r: r["n_spheres"])
    hi = max(results, key=lambda r: r["n_spheres"])
    g = hi["time_per_particle_step_s"] / lo["time_per_particle_step_s"] - 1.0
    return {"from_n": lo["n_spheres"], "to_n": hi["n_spheres"], "growth_fraction": g,
            "target_fraction": 0.30, "meets_target": bool(g < 0.30)}


def machine_info() -> dict:
    return {"python": platform.python_version(), "machine": platform.machine(),
            "cpu_count": os.cpu_count(), "load_average_1min": os.getloadavg()[0]}


def parse_args(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000, 200_000])
    p.add_argument("--steps", type=int, default=1000, help="timed steps per size")
    p.add_argument("--steps-large", type=int, default=None,
                   help="timed steps for sizes >= 100k (default: --steps)")
    p.add_argument("--warmup", type=int, default=300, help="untimed steps first (compile, first neighbour build)")
    p.add_argument("--device", default="cpu", help='"cpu" or "cuda"')
    p.add_argument("--no-bonded", action="store_true", help="skip the bonded leaf bed beside each plain bed")
    p.add_argument("--baseline-src", default=None,
                   help="another checkout's src directory: run it and this tree alternately and compare")
    p.add_argument("--repeats", type=int, default=3, help="with --baseline-src: runs per tree, size and case")
    p.add_argument("--worker", type=int, default=None, help=argparse.SUPPRESS)
    p.add_argument("--worker-bonded", action="store_true", help=argparse.SUPPRESS)
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(argv)
    if args.worker is not None:
        run = run_one_bonded if args.worker_bonded else run_one
        with contextlib.redirect_stdout(sys.stderr):  # stdout carries only the JSON line
            out = run(args.worker, args.steps, args.warmup, args.device)
        print(json.dumps(out))
        return 0
    if args.baseline_src:
        print(json.dumps(compare_with_baseline(args), indent=2))
        return 0
    results, bonded = [], []
    for n in args.sizes:
        steps = args.steps_large if (args.steps_large and n >= 100_000) else args.steps
        results.append(run_in_subprocess(n, steps, args.warmup, args.device))
        print(f"# N={n}: {results[-1]['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s "
              f"({results[-1]['particle_steps_per_cpu_s'] / 1e6:.3f} M per CPU second)", file=sys.stderr)
        if not args.no_bonded:
            b = run_in_subprocess(n, steps, args.warmup, args.device, bonded=True)
            b["bonded_over_plain_rate"] = b["particle_steps_per_s"] / results[-1]["particle_steps_per_s"]
            b["bonded_over_plain_cpu_rate"] = b["particle_steps_per_cpu_s"] / results[-1]["particle_steps_per_cpu_s"]
            bonded.append(b)
            print(f"# N={n} bonded leaves: {b['particle_steps_per_s'] / 1e6:.3f} M particle-steps/s "
                  f"({b['bonded_over_plain_rate']:.2f} of plain; per CPU second "
                  f"{b['particle_steps_per_cpu_s'] / 1e6:.3f} M, {b['bonded_over_plain_cpu_rate']:.2f} of plain)",
                  file=sys.stderr)
    print(json.dumps({"benchmark": "demcal settling bed", "machine": machine_info(), "results": results,
                      "bonded_leaf_beds": bonded, "time_per_particle_step_growth": growth(results)}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
