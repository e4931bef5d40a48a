#!/usr/bin/env python
"""Throughput with parallel bonds: a bed of bonded tea leaves beside the same number of plain spheres.

Bonded case: ``--leaves`` copies of a built-in template (default the coarse one-bud-two-leaves,
r = 1 mm, 202 spheres / 534 bonds each) stacked flat in an open-top PVC box, 2.6 sphere radii
apart, each turned by a random angle about z (seeded), falling onto each other and settling.
Plain case: the settling bed of ``benchmarks/throughput.py`` with the same number of spheres, the
same materials (fresh tea / PVC, EDEM rolling friction) and the same time step 1e-5 s.
Both run in this process, one after the other, after ``--warmup`` untimed steps each.

    python benchmarks/bonded_throughput.py --leaves 20 --steps 500

prints one JSON document: particle-steps per second of both, their ratio and the bond count.

    python benchmarks/bonded_throughput.py --hang-radius-mm 0.5 --hang-dt 5e-6

instead measures the sag of the built-in leaf held at its stem (local damping 0.7, 0.6 s), the
check of the coarse-template scaling in docs/particles.md.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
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
import throughput  # noqa: E402  (the plain-sphere bed and materials)


def build_leaf_bed(n_leaves: int, template_name: str, sphere_radius: float, device: str, seed: int = 10007,
                   **sim_kw):
    from demcal.dem import Interaction, Material, ModelBuilder, Simulation
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template(template_name, sphere_radius)
    rng = np.random.default_rng(seed)
    half = 0.5 * float(np.linalg.norm(leaf.bounding_size[:2])) + 2 * sphere_radius
    gap = 2.6 * sphere_radius
    b = ModelBuilder(gravity=(0.0, 0.0, -throughput.GRAVITY))
    tea = dict(throughput.TEA, density=leaf.density)  # the template's (mass-matched) density
    b.add_material(Material(**tea))
    b.add_material(Material(**throughput.PVC))
    b.set_interaction("tea", "tea", Interaction(**throughput.TEA_TEA))
    b.set_interaction("tea", "pvc", Interaction(**throughput.TEA_PVC))
    for k in range(n_leaves):
        a = rng.uniform(0, 2 * math.pi)
        rot = np.array([[math.cos(a), -math.sin(a), 0], [math.sin(a), math.cos(a), 0], [0, 0, 1]])
        pos = leaf.placed(rot, (half, half, sphere_radius * 1.5 + k * gap))
        first = b.n_spheres
        b.add_spheres(pos, leaf.radii, material="tea", body_ids=np.full(leaf.n_spheres, k))
        b.add_bonds(leaf.bonds + first, leaf.bond_parameters())
    lower = np.zeros(3)
    upper = np.array([2 * half, 2 * half, n_leaves * gap + 10 * sphere_radius])
    v, f = throughput.open_box_mesh(lower, upper)
    b.add_wall("box", v, f, "pvc")
    b.set_domain(lower - 4 * sphere_radius, upper + 4 * sphere_radius)
    return Simulation(b.finalize(device=device), dt=throughput.DT, seed=0, **sim_kw), leaf


def timed(sim, steps: int, warmup: int) -> tuple[float, float]:
    """(wall seconds, particle-steps per wall second) of `steps` steps after `warmup` untimed ones."""
    wall, rate, _, _ = timed_cpu(sim, steps, warmup)
    return wall, rate


def timed_cpu(sim, steps: int, warmup: int) -> tuple[float, float, float, float]:
    """As ``timed``, plus the process's CPU seconds and particle-steps per CPU second: on a shared
    machine the CPU time counts only the time the process ran (a load-robust figure)."""
    sim.step(warmup)
    _ = sim.positions()
    t0, c0 = time.perf_counter(), time.process_time()
    sim.step(steps)
    _ = sim.positions()
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    n = sim.n_active * steps
    return wall, n / wall, cpu, n / max(cpu, 1e-12)


def hang_sag(sphere_radius: float, dt: float, duration: float, template_name: str, device: str) -> dict:
    """Sag of a built-in template held at its stem under gravity (the docs' scaling check)."""
    from demcal.dem import Interaction, Material, ModelBuilder, Simulation
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template(template_name, sphere_radius)
    stem = np.nonzero(leaf.part_ids == leaf.part_names.index("stem"))[0]
    b = ModelBuilder(gravity=(0.0, 0.0, -throughput.GRAVITY))
    b.add_material(Material("tea", leaf.density, 3.3e6, 0.4))
    b.set_interaction("tea", "tea", Interaction(**throughput.TEA_TEA))
    b.add_spheres(leaf.placed(np.eye(3), (0, 0, 0.1)), leaf.radii, material="tea",
                  body_ids=np.zeros(leaf.n_spheres, int))
    b.add_bonds(leaf.bonds, leaf.bond_parameters())
    b.set_domain((-0.1, -0.1, 0.0), (0.1, 0.1, 0.2))
    # no contacts inside one leaf: the bond springs, not the Rayleigh step, limit dt
    sim = Simulation(b.finalize(device=device), dt=dt, max_rayleigh_fraction=1.0, bond_local_damping=0.7)
    st = sim.state
    for arr in (sim.model.inv_mass, sim.model.inv_inertia):  # held stem: kinematic at rest
        a = arr.numpy()
        a[stem] = 0.0
        arr.assign(a)
    p0 = st.position.numpy().astype(np.float64).copy()
    t0 = time.perf_counter()
    sim.step(int(round(duration / dt)))
    wall = time.perf_counter() - t0
    x = st.position.numpy().astype(np.float64)
    free = np.setdiff1d(np.arange(leaf.n_spheres), stem)
    dist = np.linalg.norm(p0[free] - p0[stem].mean(0), axis=1)
    tip = free[dist > 0.95 * dist.max()]
    return {"template": template_name, "sphere_radius_mm": sphere_radius * 1e3, "dt_s": dt, "duration_s": duration,
            "far_tip_sag_mm": float(1e3 * np.mean(p0[tip, 2] - x[tip, 2])),
            "mean_sag_mm": float(1e3 * np.mean(p0[free, 2] - x[free, 2])),
            "stem_moved_m": float(np.abs(x[stem] - p0[stem]).max()), "wall_time_s": wall,
            "broken_bonds": sim.broken_bond_count()}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--leaves", type=int, default=20)
    p.add_argument("--template", default="one_bud_two_leaves")
    p.add_argument("--sphere-radius-mm", type=float, default=1.0)
    p.add_argument("--steps", type=int, default=500)
    p.add_argument("--warmup", type=int, default=100)
    p.add_argument("--device", default="cpu")
    p.add_argument("--hang-radius-mm", type=float, default=None, help="measure the held-leaf sag instead")
    p.add_argument("--hang-dt", type=float, default=1.2e-5)
    p.add_argument("--hang-duration", type=float, default=0.6)
    a = p.parse_args()
    if a.hang_radius_mm is not None:
        with contextlib.redirect_stdout(sys.stderr):
            out = hang_sag(a.hang_radius_mm * 1e-3, a.hang_dt, a.hang_duration, a.template, a.device)
        print(json.dumps(out, indent=2))
        return
    with contextlib.redirect_stdout(sys.stderr):  # Warp's banners; stdout carries only the JSON
        sim, leaf = build_leaf_bed(a.leaves, a.template, a.sphere_radius_mm * 1e-3, a.device)
        n = sim.n_active
        wall_b, rate_b = timed(sim, a.steps, a.warmup)
        plain_sim = throughput.build_simulation(throughput.make_bed(n), a.device)
        wall_p, rate_p = timed(plain_sim, a.steps, a.warmup)
    bonded = {"n_spheres": n, "n_bonds": sim.bond_count(), "broken_bonds": sim.broken_bond_count(),
              "wall_time_s": wall_b, "particle_steps_per_s": rate_b, "dt_s": sim.dt}
    plain = {"n_spheres": plain_sim.n_active, "wall_time_s": wall_p, "particle_steps_per_s": rate_p,
             "dt_s": plain_sim.dt}
    print(json.dumps({"case": f"{a.leaves} x {a.template} r={a.sphere_radius_mm} mm vs plain bed",
                      "device": a.device, "steps": a.steps, "warmup_steps": a.warmup,
                      "bonded_leaves": bonded, "plain_spheres": plain,
                      "bonded_over_plain_rate": rate_b / rate_p,
                      "machine": throughput.machine_info()}, indent=2))


if __name__ == "__main__":
    main()
