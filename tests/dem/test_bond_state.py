"""The per-bond state of the parallel-bond kernel: the bond's last normal, the normal force and twist
moment as signed magnitudes along it, and the tangential vectors turned from that normal to the new one.

Expected values come from the rotation that takes one unit vector onto another (Rodrigues) and from
the definition of the stored state, never from an earlier run of the code.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import warp as wp

from demcal.dem import BondParameters, Interaction, Material, ModelBuilder, Simulation
from demcal.dem.bonds import accumulate_bond_forces
from demcal.dem.output import CHECKPOINT_VERSION, read_checkpoint, write_checkpoint

wp.config.quiet = True

R = 0.25e-3
SN, ST = 5e9, 3e9
SIGMA_C, TAU_C = 1.6e9, 1.2e9
TEA = Material("tea", 851.4, 3.3e6, 0.4)


def pair_at_rest() -> Simulation:
    """Two touching spheres along +x, bonded, at rest, no gravity."""
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.05, 0.9, 0.1))
    b.add_spheres(np.array([[0.0, 0.0, 0.0], [2 * R, 0.0, 0.0]]), np.full(2, R), material="tea",
                  body_ids=np.zeros(2, int))
    b.add_bonds(np.array([[0, 1]]), BondParameters(SN, ST, SIGMA_C, TAU_C))
    return Simulation(b.finalize("cpu"), dt=1e-7)


def put(arr, value) -> None:
    a = arr.numpy()
    a[0] = value
    arr.assign(a)


def rotation_taking(a, b) -> np.ndarray:
    """The smallest rotation taking unit vector a onto unit vector b (Rodrigues about a x b)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(np.dot(a, b))
    k = axis / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + s * K + (1 - c) * K @ K


def test_new_bonds_store_their_normal_and_zero_force():
    sim = pair_at_rest()
    st = sim.state
    np.testing.assert_array_equal(st.bond_normal.numpy()[0], [1.0, 0.0, 0.0])
    assert st.bond_normal_force_s.numpy()[0] == 0.0 and st.bond_twist_moment_s.numpy()[0] == 0.0
    np.testing.assert_array_equal(st.bond_normal_force.numpy()[0], [0.0, 0.0, 0.0])


@pytest.mark.parametrize("theta", [1e-3, 0.3, 1.5])
def test_stored_tangential_vectors_turn_by_the_smallest_rotation_from_the_last_normal(theta):
    """The bond's last normal a is tilted by theta from its present normal n = +x (the spheres at rest, so
    no increment and no spin): the shear force and bending moment, stored perpendicular to a, must come
    out as R(a -> n) applied to them (same magnitude, perpendicular to n), the normal force and twist
    moment as they were, along n."""
    sim = pair_at_rest()
    st = sim.state
    a = np.array([math.cos(theta), 0.0, math.sin(theta)])
    in_plane = np.array([-math.sin(theta), 0.0, math.cos(theta)])   # perpendicular to a, in the (a, n) plane
    ft0 = 2e-3 * in_plane + 1e-3 * np.array([0.0, 1.0, 0.0])
    mt0 = -3e-7 * in_plane + 4e-7 * np.array([0.0, 1.0, 0.0])
    put(st.bond_normal, a)
    put(st.bond_shear_force, ft0)
    put(st.bond_bend_moment, mt0)
    put(st.bond_normal_force_s, 5e-3)
    put(st.bond_twist_moment_s, -2e-7)
    accumulate_bond_forces(sim)
    n = np.array([1.0, 0.0, 0.0])
    rot = rotation_taking(a, n)
    for stored, before in ((st.bond_shear_force, ft0), (st.bond_bend_moment, mt0)):
        got = stored.numpy()[0].astype(np.float64)
        np.testing.assert_allclose(got, rot @ before, rtol=0, atol=2e-6 * np.linalg.norm(before))
        assert abs(got @ n) <= 1e-6 * np.linalg.norm(before)
    np.testing.assert_array_equal(st.bond_normal.numpy()[0], n)
    assert st.bond_normal_force_s.numpy()[0] == np.float32(5e-3)
    assert st.bond_twist_moment_s.numpy()[0] == np.float32(-2e-7)
    np.testing.assert_array_equal(st.bond_normal_force.numpy()[0], np.float32([5e-3, 0, 0]))
    np.testing.assert_array_equal(st.bond_twist_moment.numpy()[0], np.float32([-2e-7, 0, 0]))


def test_a_normal_turned_by_more_than_120_degrees_projects_at_constant_magnitude():
    """Past 120 degrees in one step (never in a sane run) the smallest rotation is ill-conditioned: the
    kernel projects onto the new tangent plane and keeps the magnitude instead."""
    sim = pair_at_rest()
    st = sim.state
    phi = math.radians(150.0)
    a = np.array([math.cos(phi), math.sin(phi), 0.0])
    u = 1e-3 * np.array([-math.sin(phi), math.cos(phi), 0.0])   # perpendicular to a
    put(st.bond_normal, a)
    put(st.bond_shear_force, u)
    accumulate_bond_forces(sim)
    # its projection onto the plane x = 0 is (0, -0.866, 0) 1e-3, rescaled to |u| = 1e-3
    np.testing.assert_allclose(st.bond_shear_force.numpy()[0], [0.0, -1e-3, 0.0], rtol=0, atol=1e-9)


def cantilever(n_spheres: int = 6) -> Simulation:
    """A bonded chain along +x under gravity -z, its first sphere held still: it swings and bends."""
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.05, 0.9, 0.1))
    x = np.arange(n_spheres) * 2 * R
    b.add_spheres(np.column_stack([x, np.zeros(n_spheres), np.zeros(n_spheres)]), np.full(n_spheres, R),
                  material="tea", body_ids=np.zeros(n_spheres, int))
    b.add_bonds(np.column_stack([np.arange(n_spheres - 1), np.arange(1, n_spheres)]),
                BondParameters(SN, ST, SIGMA_C, TAU_C))
    sim = Simulation(b.finalize("cpu"), dt=1.5e-6)
    for name in ("inv_mass", "inv_inertia"):
        arr = getattr(sim.model, name).numpy()
        arr[0] = 0.0
        getattr(sim.model, name).assign(arr)
    # a sideways kick and a spin, so every stored quantity is loaded and the normals turn
    v = sim.state.velocity.numpy()
    v[1:, 1] = 0.02
    sim.state.velocity.assign(v)
    w = sim.state.angular_velocity.numpy()
    w[1:, 0] = 5.0
    sim.state.angular_velocity.assign(w)
    return sim


BOND_ARRAYS = ("bond_normal", "bond_normal_force_s", "bond_shear_force", "bond_twist_moment_s", "bond_bend_moment")


def test_checkpoint_holds_the_bond_normals_and_a_restart_continues_bit_for_bit(tmp_path):
    sim = cantilever()
    sim.step(400)
    path = tmp_path / "chain.npz"
    sim.save_checkpoint(path)
    meta, arrays = read_checkpoint(path)
    assert meta["version"] == CHECKPOINT_VERSION == 3
    nb = sim.state.n_bonds_used
    n = arrays["state_bond_normal"][:nb].astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-6)
    x = sim.positions().astype(np.float64)
    d = x[1:] - x[:-1]
    # the normal of the last update, one step behind the saved centres
    assert np.all(np.sum(n * d / np.linalg.norm(d, axis=1)[:, None], axis=1) > math.cos(1e-3))
    assert np.abs(arrays["state_bond_normal_force_s"][:nb]).max() > 0
    assert np.abs(arrays["state_bond_twist_moment_s"][:nb]).max() > 0
    sim.step(300)
    restarted = Simulation.load_checkpoint(path)
    restarted.step(300)
    for k in BOND_ARRAYS:
        np.testing.assert_array_equal(getattr(restarted.state, k).numpy(), getattr(sim.state, k).numpy(), err_msg=k)
    np.testing.assert_array_equal(restarted.positions(), sim.positions())
    np.testing.assert_array_equal(restarted.angular_velocities(), sim.angular_velocities())


def test_a_version_2_checkpoint_is_read_with_its_normal_vectors_turned_into_magnitudes(tmp_path):
    """Versions 1 and 2 stored the normal force and twist moment as vectors along the bond: loading one
    gives their signed magnitudes along the normal of the saved centres."""
    sim = cantilever()
    sim.step(400)
    meta, arrays = sim.checkpoint()
    st = sim.state
    nb = st.n_bonds_used
    old = {k: v for k, v in arrays.items()
           if k not in ("state_bond_normal", "state_bond_normal_force_s", "state_bond_twist_moment_s")}
    old["state_bond_normal_force"] = st.bond_normal_force.numpy()
    old["state_bond_twist_moment"] = st.bond_twist_moment.numpy()
    path = tmp_path / "v2.npz"
    write_checkpoint(path, meta, old)
    with np.load(path) as f:   # written as version 2 files were
        data = dict(f)
    import json
    data["meta"] = np.array(json.dumps({**json.loads(str(data["meta"])), "version": 2}))
    np.savez_compressed(path, **data)
    restored = Simulation.load_checkpoint(path)
    rs = restored.state
    for k in ("bond_normal_force_s", "bond_twist_moment_s"):
        want = getattr(st, k).numpy()[:nb].astype(np.float64)
        got = getattr(rs, k).numpy()[:nb].astype(np.float64)
        np.testing.assert_allclose(got, want, rtol=2e-6, atol=0, err_msg=k)
    x = restored.positions().astype(np.float64)
    d = x[1:] - x[:-1]
    np.testing.assert_allclose(rs.bond_normal.numpy()[:nb], d / np.linalg.norm(d, axis=1)[:, None], atol=1e-6)
    restored.step(10)
    assert restored.bond_count() == nb
