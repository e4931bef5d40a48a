#!/usr/bin/env python
"""What each part of the parallel-bond kernel costs on the CPU: the kernel with one part taken out.

A bonded leaf bed (``benchmarks/bonded_throughput.py``, round(N / 202) coarse one-bud-two-leaves
templates) settles for ``--warmup`` steps; then the engine's CPU bond kernel (``engine``: the
eight-lane kernel of ``demcal.dem.bond_lanes`` that ``bonds.bond_launch`` picks), the scalar
kernel (``scalar``: ``demcal.dem.bonds.bond_kernel``, scatter, float64 kinematics, no damping, what
the CPU ran before the lanes and CUDA still runs) and copies of the scalar kernel with one part
removed are launched on that state, ``--reps`` launches per window, the variants taking
turns window by window (``--rounds`` windows each), the bond state restored before each window.
Process CPU ns per bond: the best and the median window of each variant.

Variants (each a diagnostic, physically wrong on purpose, never used by the engine):
``reference`` the scalar kernel as a copy (must time as ``scalar``); ``no_carry_tangential`` the
stored shear force and bending moment not turned with the bond (the normal force and twist moment
are signed magnitudes along the bond's normal and need no carry); ``no_tilt`` only their turn about
the normal by the mean spin; ``no_spin`` only their turn from the last normal to the new one; ``float32_kinematics`` relative
motion from the float32 arrays; ``no_breakage`` no breakage test; ``no_scatter`` forces not added to
the spheres; ``bare`` all of these out; ``unfused`` the reference compiled with Warp's default CPU
flags (no FMA contraction across statements, SLP depth 4); ``third_round`` the kernel of the third
round (commit 4a31243: normal force and twist moment stored as vectors and re-aligned with the new
normal each step, the tangential vectors projected onto the new tangent plane and rescaled), on
vector copies of the same bond state: the same physics as ``reference`` to float32 rounding.
The default ``--warmup 300`` times the bed in free fall, every bond force exactly zero (as in
``throughput.py``'s timed window); ``--warmup 5000`` times it landed, a third of the bonds loaded.

    python benchmarks/bond_kernel_ablation.py --n 10000

prints one JSON document: ns per bond of each variant and its difference to ``reference``, and how
far one launch of ``engine`` and of ``scalar`` on the same state differ (per written array, the largest
difference over the largest value: float32 rounding, the two compiled with different contractions).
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
    "no_carry_tangential": dict(carry_tangential=False),
    "no_tilt": dict(tilt=False),
    "no_spin": dict(spin=False),
    "float32_kinematics": dict(float64=False),
    "no_breakage": dict(breakage=False),
    "no_scatter": dict(scatter=False),
    "bare": dict(carry_tangential=False, float64=False, breakage=False, scatter=False),
    "unfused": dict(fused=False),
}


@wp.func
def _carry_normal(u: wp.vec3, n: wp.vec3) -> wp.float32:
    # (third round) the signed magnitude of a stored vector along the new bond normal
    m = wp.length(u)
    if wp.dot(u, n) < wp.float32(0.0):
        m = -m
    return m


def _kinematics(F64):
    @wp.func
    def kin(i: int, j: int, position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
            angular_velocity: wp.array(dtype=wp.vec3), position64: wp.array(dtype=wp.vec3d),
            velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d)):
        # (d, v_rigid = (u_i - u_j) + w_j x d, w_rel, w_sum)
        if wp.static(F64):
            d64 = position64[j] - position64[i]
            wi64 = angular_velocity64[i]
            wj64 = angular_velocity64[j]
            return (wp.vec3(d64), wp.vec3((velocity64[i] - velocity64[j]) + wp.cross(wj64, d64)),
                    wp.vec3(wi64 - wj64), wp.vec3(wi64 + wj64))
        d = position[j] - position[i]
        wi = angular_velocity[i]
        wj = angular_velocity[j]
        return d, velocity[i] - velocity[j] + wp.cross(wj, d), wi - wj, wi + wj
    return kin


@functools.lru_cache(maxsize=None)
def variant(carry_tangential=True, float64=True, breakage=True, scatter=True, fused=True, extra_flags="",
            tilt=True, spin=True):
    """The engine's scatter bond kernel (float64 kinematics, no damping), parts switched off at compile time."""
    CT, BRK, SCAT, TILT, SPIN = carry_tangential, breakage, scatter, tilt, spin
    kin = _kinematics(float64)
    options = bonds._cpu_contracted_options() if fused else {"cpu_compiler_flags": wp.config.cpu_compiler_flags}
    if extra_flags:
        options = {"cpu_compiler_flags": options["cpu_compiler_flags"] + " " + extra_flags}

    @wp.kernel(enable_backward=False, module="unique", module_options=options)
    def k(bond_pairs: wp.array(dtype=wp.vec2i), bond_active: wp.array(dtype=wp.int32),
          bond_normal: wp.array(dtype=wp.vec3), bond_normal_force_s: wp.array(dtype=wp.float32),
          bond_shear_force: wp.array(dtype=wp.vec3), bond_twist_moment_s: wp.array(dtype=wp.float32),
          bond_bend_moment: wp.array(dtype=wp.vec3),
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
        d, v_rigid, w_rel, w_sum = kin(i, j, position, velocity, angular_velocity, position64, velocity64,
                                       angular_velocity64)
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
        c = wp.float32(1.0)
        s = wp.float32(0.0)
        if wp.static(SPIN):
            phi = wp.float32(0.5) * wp.dot(w_sum, n) * dt
            c, s = bonds.cos_sin(phi)
        fn_s = bond_normal_force_s[b]
        mn_s = bond_twist_moment_s[b]
        ft = bond_shear_force[b]
        mt = bond_bend_moment[b]
        if wp.static(CT and not TILT):
            ft = ft * c + wp.cross(n, ft) * s
            mt = mt * c + wp.cross(n, mt) * s
        if wp.static(CT and TILT):
            a = bond_normal[b]
            cos_an = wp.dot(a, n)
            if cos_an > wp.float32(-0.5):
                h = wp.float32(1.0) / (wp.float32(1.0) + cos_an)
                ab = a + n
                v = wp.cross(a, n)
                ft = bonds._turn_tangential(ft, n, ab, v, h, c, s)
                mt = bonds._turn_tangential(mt, n, ab, v, h, c, s)
            else:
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
                bond_normal_force_s[b] = wp.float32(0.0)
                bond_shear_force[b] = wp.vec3(0.0)
                bond_twist_moment_s[b] = wp.float32(0.0)
                bond_bend_moment[b] = wp.vec3(0.0)
                return
        bond_normal[b] = n
        bond_normal_force_s[b] = fn_s
        bond_shear_force[b] = ft
        bond_twist_moment_s[b] = mn_s
        bond_bend_moment[b] = mt
        f = n * fn_s + ft
        m = n * mn_s + mt
        if wp.static(SCAT):
            wp.atomic_add(force, i, f)
            wp.atomic_sub(force, j, f)
            t_i = m + wp.cross(ci, f)
            wp.atomic_add(torque, i, t_i)
            wp.atomic_add(torque, j, wp.cross(d, f) - t_i)

    return k


@functools.lru_cache(maxsize=None)
def third_round():
    """The bond kernel of the third round (4a31243), scatter, float64 kinematics, no damping."""
    kin = _kinematics(True)

    @wp.kernel(enable_backward=False, module="unique", module_options=bonds._cpu_contracted_options())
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
        d, v_rigid, w_rel, w_sum = kin(i, j, position, velocity, angular_velocity, position64, velocity64,
                                       angular_velocity64)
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
        fn_s = _carry_normal(bond_normal_force[b], n)
        mn_s = _carry_normal(bond_twist_moment[b], n)
        ft = bonds._carry_tangential(bond_shear_force[b], n, c, s)
        mt = bonds._carry_tangential(bond_bend_moment[b], n, c, s)
        sn_a_dt = sn * (area * dt)
        st_a_dt = st * (area * dt)
        fn_s = fn_s - vn_s * sn_a_dt
        ft = ft - vt * st_a_dt
        mn_s = mn_s - wn_s * (st_a_dt * (wp.float32(0.5) * rb2))
        mt = mt - wt * (sn_a_dt * (wp.float32(0.25) * rb2))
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
        wp.atomic_add(force, i, f)
        wp.atomic_sub(force, j, f)
        t_i = m + wp.cross(ci, f)
        wp.atomic_add(torque, i, t_i)
        wp.atomic_add(torque, j, wp.cross(d, f) - t_i)

    return k


BOND_STATE = ("bond_active", "bond_normal", "bond_normal_force_s", "bond_shear_force", "bond_twist_moment_s",
              "bond_bend_moment", "force", "torque")


class Timed:
    """One kernel on the bed, its launch recorded; `window` restores the state it writes and times `reps` launches."""

    def __init__(self, sim, kernel, inputs, state: dict, dim: int | None = None):
        self.state = state   # array -> saved values
        dim = sim.state.n_bonds_used if dim is None else dim
        self.cmd = ReplayLaunch(wp.launch(kernel, dim=dim, inputs=inputs, device=sim.device, record_cmd=True))
        self.times: list[float] = []

    def once(self) -> None:
        """The saved state restored, one launch."""
        for arr, v in self.state.items():
            arr.assign(v)
        self.cmd.launch()

    def window(self, reps: int) -> None:
        self.once()
        c0 = time.process_time()
        for _ in range(reps):
            self.cmd.launch()
        self.times.append((time.process_time() - c0) / reps)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n", type=int, default=10_000, help="spheres in the bed (about)")
    p.add_argument("--warmup", type=int, default=300)
    p.add_argument("--reps", type=int, default=30)
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--only", nargs="*", help="time only these variants (and the engine)")
    p.add_argument("--flags", action="append", default=[],
                   help="also time the reference built with these extra CPU compiler flags (repeatable: one variant each)")
    a = p.parse_args(argv)
    with contextlib.redirect_stdout(sys.stderr):
        sim, _ = bonded_throughput.build_leaf_bed(max(1, round(a.n / throughput.LEAF_SPHERES)), "one_bud_two_leaves",
                                                 1e-3, "cpu")
        sim.step(a.warmup)
        st, m = sim.state, sim.model
        nb = st.n_bonds_used
        saved = {getattr(st, k): getattr(st, k).numpy().copy() for k in BOND_STATE}
        common = [m.bond_normal_stiffness, m.bond_shear_stiffness, m.bond_critical_normal_stress,
                  m.bond_critical_shear_stress, m.bond_radius, st.position, st.velocity, st.angular_velocity,
                  m.radius, st.active, st.position64, st.velocity64, st.angular_velocity64, float(sim.dt),
                  st.force, st.torque]
        inputs = [m.bond_pairs, st.bond_active, st.bond_normal, st.bond_normal_force_s, st.bond_shear_force,
                  st.bond_twist_moment_s, st.bond_bend_moment, *common]
        lanes, lanes_dim, lanes_inputs = bonds.bond_launch(sim)
        kernels = {"engine": Timed(sim, lanes, lanes_inputs, saved, lanes_dim),
                   "scalar": Timed(sim, bonds.bond_kernel(True, False, False), bonds.bond_kernel_inputs(sim), saved)}
        for name, flags in VARIANTS.items():
            if not a.only or name in a.only or name == "reference":
                kernels[name] = Timed(sim, variant(**flags), inputs, saved)
        for extra in a.flags:
            kernels[f"flags {extra}"] = Timed(sim, variant(extra_flags=extra), inputs, saved)
        if not a.only or "third_round" in a.only:
            # the third round's vector state: the same bond state, the normal parts as vectors along the normal
            vec = {k: wp.array(getattr(st, k).numpy(), dtype=wp.vec3, device=sim.device)
                   for k in ("bond_normal_force", "bond_twist_moment")}
            old = dict(saved)
            old.update({arr: arr.numpy().copy() for arr in vec.values()})
            kernels["third_round"] = Timed(sim, third_round(), [
                m.bond_pairs, st.bond_active, vec["bond_normal_force"], st.bond_shear_force, vec["bond_twist_moment"],
                st.bond_bend_moment, *common], old)
        # the engine's lanes against the scalar kernel: one launch each on the same state
        outs = {}
        for name in ("scalar", "engine"):
            kernels[name].once()
            outs[name] = {k: getattr(st, k).numpy().astype(np.float64) for k in BOND_STATE}
        lanes_vs_scalar = {k: float(np.abs(outs["engine"][k] - outs["scalar"][k]).max()
                                    / max(float(np.abs(outs["scalar"][k]).max()), 1e-300)) for k in BOND_STATE}
        loaded = int(np.count_nonzero(saved[st.bond_normal_force_s][:nb]))
        for _ in range(a.rounds):   # the kernels take turns, window by window
            for t in kernels.values():
                t.window(a.reps)
        for arr, v in saved.items():
            arr.assign(v)
    best = {k: min(t.times) * 1e9 / nb for k, t in kernels.items()}
    median = {k: float(np.median(t.times)) * 1e9 / nb for k, t in kernels.items()}
    ref = best["reference"]
    print(json.dumps({"benchmark": "demcal bond kernel ablation (CPU ns per bond)", "n_spheres": sim.n_active,
                      "n_bonds": nb, "loaded_bonds": loaded, "ns_per_bond": best,
                      "lanes_vs_scalar_max_difference_over_max_value": lanes_vs_scalar, "median_ns_per_bond": median,
                      "saved_ns_per_bond": {k: ref - v for k, v in best.items() if k not in ("engine", "scalar", "reference")},
                      "machine": throughput.machine_info()}, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
