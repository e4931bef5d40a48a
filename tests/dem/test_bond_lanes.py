"""The CPU bond kernel runs eight bonds at a time in SIMD lanes (``demcal.dem.bond_lanes``): each lane must
give its own bond's analytic one-step result whatever its neighbours in the group do (a tilted or flipped
last normal, a fast spin, a stretch, a stored load, a bond that breaks or loses a sphere), in a full group
of eight intact bonds (vector stores), in a full group with a broken bond (stores lane by lane) and in the
short last group.

Expected values come from the definitions (Rodrigues rotations, the Potyondy-Cundall increment, the force
and torque of a stored state), never from an earlier run of the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from demcal.dem import BondParameters, Interaction, Material, ModelBuilder, Simulation
from demcal.dem import bond_lanes
from demcal.dem.bonds import accumulate_bond_forces, bond_launch

wp.config.quiet = True

R = 0.25e-3
SN, ST = 5e9, 3e9
SIGMA_C, TAU_C = 1.6e9, 1.2e9
DT = 1e-7
TEA = Material("tea", 851.4, 3.3e6, 0.4)
# bonds 0-7: a full group of intact bonds; 8-15: a full group with a breaking bond and a lost sphere;
# 16-18: the short last group
KINDS = ["rest", "tilt", "flip", "spin", "load", "stretch", "tilt_large", "load",
         "break", "gone", "tilt", "spin", "load", "stretch", "rest", "flip",
         "load", "break", "spin"]
THETA = {"tilt": 0.3, "tilt_large": 1.0}
FLIP = math.radians(150.0)
SPIN = 0.5    # rad per step: past the series branch of the mean spin's cos/sin (its series is off by 2e-5 here)
V0 = 1e-3     # m/s, the stretch


def frames(k: int) -> np.ndarray:
    """An orthonormal right-handed frame (n, p, q) per pair, seeded."""
    rng = np.random.default_rng(17)
    out = []
    for _ in range(k):
        m, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        if np.linalg.det(m) < 0:
            m[:, 2] *= -1
        out.append(m.T)
    return np.array(out)


def rotation_taking(a, b) -> np.ndarray:
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def build(kinds):
    fr = frames(len(kinds))
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.05, 0.9, 0.1))
    pos = []
    for k, (n, _, _) in enumerate(fr):
        c = np.array([20 * R * k, 0.0, 0.0])
        pos += [c, c + 2 * R * n]
    m = len(kinds)
    b.add_spheres(np.array(pos), np.full(2 * m, R), material="tea", body_ids=np.repeat(np.arange(m), 2))
    b.add_bonds(np.column_stack([2 * np.arange(m), 2 * np.arange(m) + 1]), BondParameters(SN, ST, SIGMA_C, TAU_C))
    return Simulation(b.finalize("cpu"), dt=DT), fr


@pytest.mark.parametrize("count, shift", [(19, 0), (8, 0), (8, 3), (9, 8), (7, 1), (1, 4)])
def test_every_lane_gives_its_own_bonds_analytic_step(count, shift):
    kinds = (KINDS[shift:] + KINDS[:shift])[:count]
    sim, fr = build(kinds)
    st = sim.state
    assert bond_launch(sim)[0] is bond_lanes.bond_lanes_kernel()
    area = math.pi * sim.model.bond_radius.numpy().astype(np.float64) ** 2
    a = st.bond_normal.numpy()
    fn = st.bond_normal_force_s.numpy()
    mn = st.bond_twist_moment_s.numpy()
    ft = st.bond_shear_force.numpy()
    mt = st.bond_bend_moment.numpy()
    vel = st.velocity.numpy()
    ang = st.angular_velocity.numpy()
    act = st.active.numpy()
    want = {}
    for k, kind in enumerate(kinds):
        n, p, q = fr[k]
        if kind.startswith("tilt"):
            th = THETA[kind]
            a[k] = math.cos(th) * n + math.sin(th) * p
            inplane = -math.sin(th) * n + math.cos(th) * p   # perpendicular to a
            ft[k] = 2e-3 * inplane + 1e-3 * q
            mt[k] = -3e-7 * inplane + 4e-7 * q
            fn[k], mn[k] = 5e-3, -2e-7
            rot = rotation_taking(a[k].astype(np.float64), n)
            want[k] = dict(fn=5e-3, mn=-2e-7, ft=rot @ ft[k], mt=rot @ mt[k])
        elif kind == "flip":
            a[k] = math.cos(FLIP) * n + math.sin(FLIP) * p
            ft[k] = 1e-3 * (-math.sin(FLIP) * n + math.cos(FLIP) * p)
            # projected onto the plane normal to n and rescaled to its magnitude
            want[k] = dict(fn=0.0, mn=0.0, ft=-1e-3 * p, mt=np.zeros(3))
        elif kind == "spin":
            ft[k] = 1e-3 * p
            mt[k] = 2e-7 * q
            ang[2 * k] = ang[2 * k + 1] = (SPIN / DT) * n
            # turned about n by the mean spin: p -> cos p + sin q, q -> cos q - sin p
            c, s = math.cos(SPIN), math.sin(SPIN)
            want[k] = dict(fn=0.0, mn=0.0, ft=1e-3 * (c * p + s * q), mt=2e-7 * (c * q - s * p))
        elif kind == "load":
            fn[k], mn[k] = 5e-3, -2e-7
            ft[k] = 1e-3 * p
            mt[k] = 3e-7 * q
            want[k] = dict(fn=5e-3, mn=-2e-7, ft=1e-3 * p, mt=3e-7 * q)
        elif kind == "stretch":
            vel[2 * k] = -V0 * n   # i moves away from j
            want[k] = dict(fn=V0 * SN * area[k] * DT, mn=0.0, ft=np.zeros(3), mt=np.zeros(3))
        elif kind == "break":
            fn[k] = 2 * SIGMA_C * area[k]   # tensile stress twice the critical one
            ft[k] = 1e-3 * p
            want[k] = "broken"
        elif kind == "gone":
            fn[k] = 5e-3
            act[2 * k + 1] = 0
            want[k] = "broken"
        else:
            want[k] = dict(fn=0.0, mn=0.0, ft=np.zeros(3), mt=np.zeros(3))
    for arr, val in ((st.bond_normal, a), (st.bond_normal_force_s, fn), (st.bond_twist_moment_s, mn),
                     (st.bond_shear_force, ft), (st.bond_bend_moment, mt), (st.velocity, vel),
                     (st.angular_velocity, ang), (st.active, act)):
        arr.assign(val)
    st.force.zero_()
    st.torque.zero_()
    accumulate_bond_forces(sim)

    bact = st.bond_active.numpy()
    got = dict(fn=st.bond_normal_force_s.numpy().astype(np.float64), mn=st.bond_twist_moment_s.numpy().astype(np.float64),
               ft=st.bond_shear_force.numpy().astype(np.float64), mt=st.bond_bend_moment.numpy().astype(np.float64))
    normals = st.bond_normal.numpy().astype(np.float64)
    force = st.force.numpy().astype(np.float64)
    torque = st.torque.numpy().astype(np.float64)
    for k, kind in enumerate(kinds):
        n = fr[k][0]
        i, j = 2 * k, 2 * k + 1
        if want[k] == "broken":
            assert bact[k] == 0, (k, kind)
            np.testing.assert_array_equal(force[[i, j]], 0.0, err_msg=f"{k} {kind}")
            np.testing.assert_array_equal(torque[[i, j]], 0.0, err_msg=f"{k} {kind}")
            if kind == "break":
                for key in got:
                    np.testing.assert_array_equal(got[key][k], 0.0, err_msg=f"{k} {kind} {key}")
            continue
        assert bact[k] == 1, (k, kind)
        np.testing.assert_allclose(normals[k], n, atol=2e-7, err_msg=f"{k} {kind}")
        w = want[k]
        for key, scale in (("fn", 5e-3), ("mn", 2e-7), ("ft", 2e-3), ("mt", 4e-7)):
            np.testing.assert_allclose(got[key][k], w[key], rtol=0, atol=2e-6 * scale, err_msg=f"{k} {kind} {key}")
        # the force on i is the stored state's, the reaction on j; torques: m + c_i x f and d x f - t_i
        f = n * w["fn"] + w["ft"]
        m = n * w["mn"] + w["mt"]
        t_i = m + np.cross(R * n, f)
        t_j = np.cross(2 * R * n, f) - t_i
        np.testing.assert_allclose(force[i], f, rtol=0, atol=4e-6 * 5e-3, err_msg=f"{k} {kind} f_i")
        np.testing.assert_allclose(force[j], -f, rtol=0, atol=4e-6 * 5e-3, err_msg=f"{k} {kind} f_j")
        np.testing.assert_allclose(torque[i], t_i, rtol=0, atol=4e-6 * 2e-6, err_msg=f"{k} {kind} t_i")
        np.testing.assert_allclose(torque[j], t_j, rtol=0, atol=4e-6 * 2e-6, err_msg=f"{k} {kind} t_j")
