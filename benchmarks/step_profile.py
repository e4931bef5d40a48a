#!/usr/bin/env python
"""Where a step's time goes: CPU time of each kernel of the bonded leaf bed and the plain bed.

The beds are those of ``benchmarks/throughput.py`` (plain: N spheres settling in a box; bonded:
round(N / 202) coarse one-bud-two-leaves templates, 534 bonds each, falling onto each other).
After ``--warmup`` untimed steps, each of ``--steps`` steps replays the step's recorded launches one
by one (the CPU path of ``Simulation.step``: rebuild threshold, clear, contacts, bonds, integrate,
walls, neighbour rebuild when flagged) and books each launch's process CPU time to its kernel
(``window_with_timer_overhead``: the whole window, with this script's own timing calls).
``--repeats`` timed windows follow each other on the same bed; the medians are reported.

    python benchmarks/step_profile.py --sizes 10000 50000 200000 --steps 200 --repeats 3

prints one JSON document: per N and bed, ns per sphere and step of each kernel (and of the neighbour
rebuilds), the bond kernel's ns per bond, the sum, and for the bonded bed the ratio of the plain
bed's step time to its own (the bonded/plain rate of throughput.py, measured here kernel by kernel)
and the bond-kernel time per bond that a bonded/plain rate of 0.6 would leave (``bond_ns_for_0_6``).

It reads the simulation's recorded launches (private attributes): a diagnostic, not an API.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import time

import numpy as np

try:
    import warp

    warp.config.quiet = True
except ImportError:  # pragma: no cover
    pass

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bonded_throughput  # noqa: E402
import throughput  # noqa: E402

KERNEL_NAMES = {"clear_forces": "clear", "contact_forces": "contacts", "parallel_bond_forces": "bonds",
                "integrate": "integrate", "advance_walls": "walls"}


def kernel_label(cmd) -> str:
    key = cmd.cmd.kernel.key
    return next((label for name, label in KERNEL_NAMES.items() if key.endswith(name)), key)


def profile_window(sim, steps: int) -> dict:
    """CPU ns of each kernel (and of the rebuilds) over `steps` steps, one step at a time."""
    ns: dict[str, int] = {}
    flag = sim._monitor_views[0]
    c_all = time.process_time_ns()
    for _ in range(steps):
        sim._update_threshold(1)
        for cmd in sim._launches():
            c0 = time.process_time_ns()
            cmd.launch()
            label = kernel_label(cmd)
            ns[label] = ns.get(label, 0) + time.process_time_ns() - c0
        sim.step_count += 1
        sim.time = sim.step_count * sim.dt
        sim._wall_steps += 1
        if flag[0] != 0:
            c0 = time.process_time_ns()
            sim._measure_skin()
            sim._rebuild()
            ns["rebuild"] = ns.get("rebuild", 0) + time.process_time_ns() - c0
    ns["window_with_timer_overhead"] = time.process_time_ns() - c_all
    return ns


def profile(sim, steps: int, warmup: int, repeats: int) -> dict:
    sim.step(warmup)
    n = sim.n_active
    windows = [profile_window(sim, steps) for _ in range(repeats)]
    labels = sorted({k for w in windows for k in w}, key=lambda k: (k.startswith("window"), k))
    per_sphere = {k: float(np.median([w.get(k, 0) for w in windows])) / (n * steps) for k in labels}
    out = {"n_spheres": n, "steps": steps, "repeats": repeats, "ns_per_sphere_step": per_sphere,
           "kernels_sum_ns_per_sphere_step": sum(v for k, v in per_sphere.items() if not k.startswith("window"))}
    nb = sim.bond_count()
    if nb:
        out["bonds_per_sphere"] = nb / n
        out["bond_kernel_ns_per_bond"] = per_sphere.get("bonds", 0.0) * n / nb
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sizes", type=int, nargs="+", default=[10_000, 50_000, 200_000])
    p.add_argument("--steps", type=int, default=200)
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--repeats", type=int, default=3)
    a = p.parse_args(argv)
    rows = []
    for n in a.sizes:
        with contextlib.redirect_stdout(sys.stderr):
            sim, _ = bonded_throughput.build_leaf_bed(max(1, round(n / throughput.LEAF_SPHERES)),
                                                     "one_bud_two_leaves", 1e-3, "cpu")
            bonded = profile(sim, a.steps, a.warmup, a.repeats)
            del sim
            plain = profile(throughput.build_simulation(throughput.make_bed(n), "cpu"), a.steps, a.warmup, a.repeats)
        t_plain, t_bonded = plain["kernels_sum_ns_per_sphere_step"], bonded["kernels_sum_ns_per_sphere_step"]
        other = t_bonded - bonded["ns_per_sphere_step"].get("bonds", 0.0)
        # a bonded step of t_plain / 0.6 leaves this much for the bond kernel, per bond
        bonded["bonded_over_plain_rate"] = t_plain / t_bonded
        bonded["bond_ns_for_0_6"] = (t_plain / 0.6 - other) / bonded["bonds_per_sphere"]
        rows.append({"n": n, "plain": plain, "bonded": bonded})
        print(f"# N={n}: plain {t_plain:.1f} ns, bonded {t_bonded:.1f} ns per sphere-step (ratio "
              f"{t_plain / t_bonded:.3f}); bond kernel {bonded['bond_kernel_ns_per_bond']:.1f} ns per bond, "
              f"0.6 would need {bonded['bond_ns_for_0_6']:.1f}", file=sys.stderr)
    print(json.dumps({"benchmark": "demcal step profile (CPU ns per sphere and step, per kernel)",
                      "machine": throughput.machine_info(), "results": rows}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
