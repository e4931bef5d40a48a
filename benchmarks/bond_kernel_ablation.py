#!/usr/bin/env python
"""What each part of the parallel-bond kernel costs on the CPU: the kernel with one part taken out.

A bonded leaf bed (``benchmarks/bonded_throughput.py``, round(N / 202) coarse one-bud-two-leaves
templates) settles for ``--warmup`` steps; then the engine's bond kernel
(``demcal.dem.bonds.bond_kernel``, scatter, float64 kinematics, no damping) and copies of it with
one part removed are launched on that state, ``--reps`` launches per window, best of ``--rounds``
windows, the bond state restored before each window. Process CPU ns per bond.

Variants (each a diagnostic, physically wrong on purpose, never used by the engine):
``reference`` the engine's kernel as a copy (must time as ``engine``); ``no_carry_normal`` the stored
normal force and twist moment taken as they are (no re-alignment with the new normal);
``no_carry_tangential`` the stored shear force and bending moment not projected/turned;
``no_carry`` neither; ``float32_kinematics`` relative motion from the float32 arrays; ``no_breakage``
no breakage test; ``no_scatter`` forces not added to the spheres; ``bare`` all of these out;
``unfused`` the reference compiled with Warp's default CPU flags (no FMA contraction across statements,
SLP depth 4: the build of main before the third round; same physics, last-bit rounding differs).
The default ``--warmup 300`` times the bed in free fall, every bond force exactly zero (as in
``throughput.py``'s timed window); ``--warmup 5000`` times it landed, a third of the bonds loaded.

    python benchmarks/bond_kernel_ablation.py --n 10000

prints one JSON document: ns per bond of each variant and its difference to ``reference``.
"""

from __future__ import annotations

import argparse
import contextlib
import functools
import json
import os
import sys
import time

import numpy as np
import warp as wp

wp.config.quiet = True

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bonded_throughput  # noqa: E402
import throughput  # noqa: E402

from demcal.dem import bonds  # noqa: E402
from demcal.dem.launch import ReplayLaunch  # noqa: E402

VARIANTS = {
    "reference": {},
    "no_carry_normal": dict(carry_normal=False),
    "no_carry_tangential": dict(carry_tangential=False),
    "no_carry": dict(carry_normal=False, carry_tangential=False),
    "float32_kinematics": dict(float64=False),
    "no_breakage": dict(breakage=False),
    "no_scatter": dict(scatter=False),
    "bare": dict(carry_normal=False, carry_tangential=False, float64=False, breakage=False, scatter=False),
    "unfused": dict(fused=False),
}


@functools.lru_cache(maxsize=None)
def variant(carry_normal=True, carry_tangential=True, float64=True, breakage=True, scatter=True, fused=True):
    """The engine's scatter bond kernel (float64 kinematics, no damping), parts switched off at compile time."""
    CN, CT, F64, BRK, SCAT = carry_normal, carry_tangential, float64, breakage, scatter

    options = bonds._cpu_contracted_options() if fused else {"cpu_compiler_flags": wp.config.cpu_compiler_flags}

    @wp.kernel(enable_backward=False, module="unique", module_options=options)
    def k(bond_pairs: wp.array(dtype=wp.vec2i), bond_active: wp.array(dtype=wp.int32),
          bond_normal_force: wp.array(dtype=wp.vec3), bond_shear_force: wp.array(dtype=wp.vec3),
          bond_twist_moment: wp.array(dtype=wp.vec3), bond_bend_moment: wp.array(dtype=wp.vec3),
          bond_normal_stiffness: wp.array(dtype=wp.float32), bond_shear_stiffness: wp.array(dtype=wp.float32),
          bond_critical_normal_stress: wp.array(dtype=wp.float32),
          bond_critical_shear_stress: wp.array(dtype=wp.float32), bond_radius: wp.array(dtype=wp.float32),
          position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
          angular_velocity: wp.array(dtype=wp.vec3), radius: wp.array(dtype=wp.float32),
          active: wp.array(dtype=wp.int32), position64: wp.array(dtype=wp.vec3d),
          velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d), dt: wp.float32,
          force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3)):
        b = wp.tid()
        if bond_active[b] == 0:
            return
        pair = bond_pairs[b]
        i = pair[0] & 0x7FFFFFFF
        j = pair[1] & 0x7FFFFFFF
        if active[i] == 0 or active[j] == 0:
            bond_active[b] = 0
            return
        d = wp.vec3()
        v_rigid = wp.vec3()
        w_rel = wp.vec3()
        w_sum = wp.vec3()
        if wp.static(F64):
            d64 = position64[j] - position64[i]
            d = wp.vec3(d64)
            wi64 = angular_velocity64[i]
            wj64 = angular_velocity64[j]
            v_rigid = wp.vec3((velocity64[i] - velocity64[j]) + wp.cross(wj64, d64))
            w_rel = wp.vec3(wi64 - wj64)
            w_sum = wp.vec3(wi64 + wj64)
        else:
            d = position[j] - position[i]
            wi = angular_velocity[i]
            wj = angular_velocity[j]
            v_rigid = velocity[i] - velocity[j] + wp.cross(wj, d)
            w_rel = wi - wj
            w_sum = wi + wj
        dist = wp.length(d)
        if dist <= wp.float32(0.0):
            return
        n = d * (wp.float32(1.0) / dist)
        ri = radius[i]
        rj = radius[j]
        ci = n * (ri + wp.float32(0.5) * (dist - ri - rj))
        v_rel = v_rigid + wp.cross(w_rel, ci)
        vn_s = wp.dot(v_rel, n)
        vt = v_rel - n * vn_s
        wn_s = wp.dot(w_rel, n)
        wt = w_rel - n * wn_s
        rb = bond_radius[b]
        rb2 = rb * rb
        area = bonds.PI * rb2
        sn = bond_normal_stiffness[b]
        st = bond_shear_stiffness[b]
        phi = wp.float32(0.5) * wp.dot(w_sum, n) * dt
        c, s = bonds.cos_sin(phi)
        fn_s = bond_normal_force[b][0]
        mn_s = bond_twist_moment[b][0]
        if wp.static(CN):
            fn_s = bonds._carry_normal(bond_normal_force[b], n)
            mn_s = bonds._carry_normal(bond_twist_moment[b], n)
        ft = bond_shear_force[b]
        mt = bond_bend_moment[b]
        if wp.static(CT):
            ft = bonds._carry_tangential(ft, n, c, s)
            mt = bonds._carry_tangential(mt, n, c, s)
        sn_a_dt = sn * (area * dt)
        st_a_dt = st * (area * dt)
        fn_s = fn_s - vn_s * sn_a_dt
        ft = ft - vt * st_a_dt
        mn_s = mn_s - wn_s * (st_a_dt * (wp.float32(0.5) * rb2))
        mt = mt - wt * (sn_a_dt * (wp.float32(0.25) * rb2))
        if wp.static(BRK):
            area_r = area * rb
            if bonds.breaks(mt, ft, bond_critical_normal_stress[b] * area_r - fn_s * rb,
                            bond_critical_shear_stress[b] * area_r - wp.float32(2.0) * wp.abs(mn_s), rb):
                bond_active[b] = 0
                bond_normal_force[b] = wp.vec3(0.0)
                bond_shear_force[b] = wp.vec3(0.0)
                bond_twist_moment[b] = wp.vec3(0.0)
                bond_bend_moment[b] = wp.vec3(0.0)
                return
        fn = n * fn_s
        mn = n * mn_s
        bond_normal_force[b] = fn
        bond_shear_force[b] = ft
        bond_twist_moment[b] = mn
        bond_bend_moment[b] = mt
        f = fn + ft
        m = mn + mt
        if wp.static(SCAT):
            wp.atomic_add(force, i, f)
            wp.atomic_sub(force, j, f)
            t_i = m + wp.cross(ci, f)
            wp.atomic_add(torque, i, t_i)
            wp.atomic_add(torque, j, wp.cross(d, f) - t_i)

    return k


BOND_STATE = ("bond_active", "bond_normal_force", "bond_shear_force", "bond_twist_moment", "bond_bend_moment",
              "force", "torque")


def time_kernel(sim, kernel, inputs, reps: int, rounds: int) -> float:
    """Best CPU seconds of one launch over `rounds` windows of `reps` launches (state restored per window)."""
    st = sim.state
    saved = {k: getattr(st, k).numpy().copy() for k in BOND_STATE}
    cmd = ReplayLaunch(wp.launch(kernel, dim=st.n_bonds_used, inputs=inputs, device=sim.device, record_cmd=True))
    best = float("inf")
    for _ in range(rounds):
        for k, v in saved.items():
            getattr(st, k).assign(v)
        cmd.launch()
        c0 = time.process_time()
        for _ in range(reps):
            cmd.launch()
        best = min(best, (time.process_time() - c0) / reps)
    for k, v in saved.items():
        getattr(st, k).assign(v)
    return best


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=10_000, help="spheres in the bed (about)")
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--reps", type=int, default=30)
    p.add_argument("--rounds", type=int, default=5)
    a = p.parse_args(argv)
    with contextlib.redirect_stdout(sys.stderr):
        sim, _ = bonded_throughput.build_leaf_bed(max(1, round(a.n / throughput.LEAF_SPHERES)), "one_bud_two_leaves",
                                                 1e-3, "cpu")
        sim.step(a.warmup)
        st, m = sim.state, sim.model
        nb = st.n_bonds_used
        inputs = [m.bond_pairs, st.bond_active, st.bond_normal_force, st.bond_shear_force, st.bond_twist_moment,
                  st.bond_bend_moment, m.bond_normal_stiffness, m.bond_shear_stiffness, m.bond_critical_normal_stress,
                  m.bond_critical_shear_stress, m.bond_radius, st.position, st.velocity, st.angular_velocity,
                  m.radius, st.active, st.position64, st.velocity64, st.angular_velocity64, float(sim.dt),
                  st.force, st.torque]
        out = {"engine": time_kernel(sim, bonds.bond_kernel(True, False, False), bonds.bond_kernel_inputs(sim),
                                     a.reps, a.rounds) * 1e9 / nb}
        for name, flags in VARIANTS.items():
            out[name] = time_kernel(sim, variant(**flags), inputs, a.reps, a.rounds) * 1e9 / nb
    ref = out["reference"]
    print(json.dumps({"benchmark": "demcal bond kernel ablation (CPU ns per bond)", "n_spheres": sim.n_active,
                      "n_bonds": nb, "ns_per_bond": out,
                      "saved_ns_per_bond": {k: ref - v for k, v in out.items() if k not in ("engine", "reference")},
                      "machine": throughput.machine_info()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
