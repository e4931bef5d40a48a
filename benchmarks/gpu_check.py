#!/usr/bin/env python
"""One prepared check of the CUDA path (issue 15): run it the first time a GPU is at hand.

    python benchmarks/gpu_check.py --device cuda > gpu_check.json      # <= ~5 min on one H100
    python benchmarks/gpu_check.py --device cpu                        # dry run (small sizes)

prints one JSON document with:

* ``cuda_tests``: the project's CUDA tests (``pytest -m cuda tests/dem``): passed / failed / skipped;
* ``determinism``: one bonded, walled, colliding bed run twice with CUDA graphs on and twice with
  them off (gather forces: no float atomics): positions bit for bit equal within each pair, and
  the largest difference between graph on and off;
* ``skin_overrun``: spheres dropped at 1.5 m/s in batches chosen from the measured speed: per
  batch the largest displacement since the last neighbour build against half the skin (must stay
  below 1), the batch lengths used, and a fixed 64-step batch that must be caught overrunning;
* ``throughput``: plain and bonded beds (``benchmarks/throughput.py``'s settling bed and leaf bed)
  at 10k / 100k / 1M spheres (``--sizes``), graph on and off, M particle-steps/s;
* ``repose``: ``repose-tiny`` and ``repose-quick`` on the device: angle and wall time.

Each part reports its own error instead of stopping the others.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import subprocess
import sys
import time
import traceback

import numpy as np

try:  # keep Warp's start-up banner off stdout (the JSON goes there)
    import warp

    warp.config.quiet = True
except ImportError:  # pragma: no cover
    pass

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import bonded_throughput  # noqa: E402
import throughput  # noqa: E402

R = 1e-3


def guarded(fn):
    """Run one part; an exception becomes {"error": ...} so the other parts still report."""
    def wrapper(*args, **kw):
        t0 = time.perf_counter()
        try:
            out = fn(*args, **kw)
        except Exception as exc:  # noqa: BLE001 - reported, not hidden
            out = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()[-2000:]}
        out["seconds"] = time.perf_counter() - t0
        print(f"# {fn.__name__}: {out.get('error', 'done')} ({out['seconds']:.1f} s)", file=sys.stderr)
        return out
    return wrapper


@guarded
def cuda_tests(device: str) -> dict:
    root = os.path.dirname(HERE)
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-m", "cuda", "-p", "no:cacheprovider",
                           os.path.join(root, "tests", "dem")], capture_output=True, text=True, cwd=root)
    tail = (proc.stdout + proc.stderr).strip().splitlines()[-1:] or [""]
    counts = {}
    for word in ("passed", "failed", "skipped", "error", "deselected"):
        for part in tail[0].replace(",", " ").split(" in ")[0].split("  "):
            bits = part.split()
            for k in range(len(bits) - 1):
                if bits[k + 1].startswith(word):
                    counts[word] = int(bits[k])
    return {"returncode": proc.returncode, "summary": tail[0], **counts}


def _colliding_bonded_bed(device: str, **kw):
    """Bonded pairs and free spheres thrown at each other and at the walls of a box."""
    from demcal.dem import BondParameters, Interaction, Material, ModelBuilder, Simulation, box_mesh

    rng = np.random.default_rng(11)
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(Material("tea", 851.4, 3.3e6, 0.4))
    b.add_material(Material("pvc", 1200.0, 1.8e10, 0.45))
    b.set_interaction("tea", "tea", Interaction(0.3, 0.6, 0.1))
    b.set_interaction("tea", "pvc", Interaction(0.3, 0.5, 0.05))
    g = np.stack(np.meshgrid(*[np.arange(10)] * 3, indexing="ij"), -1).reshape(-1, 3)
    pos = (g + 0.5) * 2.3 * R
    b.add_spheres(pos, R, "tea", velocities=rng.normal(0, 0.5, g.shape), body_ids=np.arange(len(g)) // 2)
    b.add_bonds(np.arange(len(g)).reshape(-1, 2), BondParameters(5e7, 3e7, 1e6, 1e6))
    side = 10 * 2.3 * R
    b.add_wall("box", box_mesh("box", (0, 0, 0), (side, side, 2 * side), "pvc"), material="pvc")
    return Simulation(b.finalize(device=device), dt=1e-6, **kw)


@guarded
def determinism(device: str, steps: int) -> dict:
    runs = {}
    for graph in (True, False):
        for rep in range(2):
            sim = _colliding_bonded_bed(device, use_cuda_graph=graph)
            sim.step(steps)
            runs[(graph, rep)] = (sim.positions(), sim.broken_bond_count(), sim.force_mode)
    same = {f"graph_{'on' if g else 'off'}_bitwise_equal": bool(np.array_equal(runs[(g, 0)][0], runs[(g, 1)][0]))
            for g in (True, False)}
    diff = float(np.abs(runs[(True, 0)][0] - runs[(False, 0)][0]).max())
    return {"steps": steps, "force_mode": runs[(True, 0)][2], "spheres": int(len(runs[(True, 0)][0])),
            "broken_bonds": int(runs[(True, 0)][1]), **same, "max_difference_graph_on_vs_off_m": diff}


@guarded
def skin_overrun(device: str, steps: int) -> dict:
    from demcal.dem import Interaction, Material, ModelBuilder, Simulation, plate_mesh
    from demcal.errors import DemcalError

    def dropped(**kw):
        b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
        b.add_material(Material("tea", 851.4, 3.3e6, 0.4))
        b.set_interaction("tea", "tea", Interaction(0.3, 0.5, 0.05))
        g = np.stack(np.meshgrid(np.arange(20), np.arange(20), np.arange(3), indexing="ij"), -1).reshape(-1, 3)
        pos = g * np.array([2.2, 2.2, 2.05]) * R + np.array([0.0, 0.0, 3 * R])
        vel = np.tile([0.0, 0.0, -1.5], (len(g), 1))
        vel[:, 2] *= 1.0 + 0.15 * g[:, 2]   # upper layers catch up
        b.add_spheres(pos, R, "tea", velocities=vel)
        b.add_wall("plate", plate_mesh("plate", (-0.01, -0.01), (0.06, 0.06), 0.0, "tea"), material="tea")
        b.set_domain((-0.02, -0.02, -0.01), (0.07, 0.07, 0.03))
        return Simulation(b.finalize(device=device), dt=1e-6, skin=0.1 * R, batched=True, graph_steps=64, **kw)

    sim = dropped()
    ratios, lengths = [], []

    def record(rec):
        ratios.append(rec.max_displacement / (0.5 * rec.skin))
        lengths.append(rec.steps)

    sim.batch_hook = record
    sim.step(steps)
    caught = False
    try:
        dropped(fixed_batch=True).step(steps)
    except DemcalError as exc:
        caught = "contacts may have been missed" in str(exc)
    return {"steps": sim.step_count, "batches": sim.batches, "batch_lengths_seen": sorted(set(lengths)),
            "max_displacement_over_half_skin": float(max(ratios)), "fits": bool(max(ratios) <= 1.0),
            "fixed_64_step_batches_caught_overrunning": caught}


@guarded
def throughput_part(device: str, sizes: list[int], steps: int) -> dict:
    rows = []
    for n in sizes:
        for kind in ("plain", "bonded"):
            for graph in (True, False):
                if kind == "plain":
                    sim = throughput.build_simulation(throughput.make_bed(n), device, use_cuda_graph=graph)
                else:
                    sim, _ = bonded_throughput.build_leaf_bed(max(1, round(n / throughput_leaf())),
                                                              "one_bud_two_leaves", R, device, use_cuda_graph=graph)
                wall, rate = bonded_throughput.timed(sim, steps, max(steps // 4, 20))
                rows.append({"n_spheres": int(sim.n_active), "case": kind, "cuda_graph": graph, "steps": steps,
                             "wall_time_s": wall, "M_particle_steps_per_s": rate / 1e6,
                             "batches": sim.batches, "neighbour_builds": sim.lists.builds})
                print(f"#   {kind} {sim.n_active} graph={graph}: {rate / 1e6:.2f} M/s", file=sys.stderr)
    return {"rows": rows}


def throughput_leaf() -> int:
    return throughput.LEAF_SPHERES


@guarded
def repose(device: str, presets: list[str]) -> dict:
    from demcal.rigs.repose import run_repose_test
    from demcal.rigs.repose_config import load_repose_config

    out = {}
    for name in presets:
        cfg = load_repose_config(name, overrides={"solver.device": device})
        t0 = time.perf_counter()
        res = run_repose_test(cfg, seed=0)
        out[name] = {"angle_deg": res.angle_deg, "wall_time_s": time.perf_counter() - t0,
                     "spheres": res.n_particles, "simulated_time_s": res.simulated_time_s}
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda", help='"cuda" (the check) or "cpu" (a dry run of the script)')
    p.add_argument("--sizes", type=int, nargs="+", default=None,
                   help="throughput bed sizes (default 10k 100k 1M on CUDA, 2k 10k on the CPU)")
    p.add_argument("--steps", type=int, default=None, help="timed steps per throughput run")
    p.add_argument("--repose", nargs="*", default=None, help="repose presets (default tiny and quick; cpu: tiny)")
    a = p.parse_args(argv)
    cuda = a.device.startswith("cuda")
    sizes = a.sizes or ([10_000, 100_000, 1_000_000] if cuda else [2_000, 10_000])
    steps = a.steps or (500 if cuda else 100)
    presets = a.repose if a.repose is not None else (["repose-tiny", "repose-quick"] if cuda else ["repose-tiny"])
    with contextlib.redirect_stdout(sys.stderr):   # stdout carries only the JSON
        import warp as wp

        wp.init()
        dev = wp.get_device(a.device)
        report = {"device": a.device, "device_name": dev.name, "warp": wp.__version__,
                  "machine": {"python": platform.python_version(), "cpu_count": os.cpu_count(),
                              "load_average_1min": os.getloadavg()[0]}}
        report["cuda_tests"] = cuda_tests(a.device)
        report["determinism"] = determinism(a.device, 2000 if cuda else 300)
        report["skin_overrun"] = skin_overrun(a.device, 3000 if cuda else 650)
        report["throughput"] = throughput_part(a.device, sizes, steps)
        report["repose"] = repose(a.device, presets)
    print(json.dumps(report, indent=2, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
