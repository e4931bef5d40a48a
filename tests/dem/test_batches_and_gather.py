"""The CUDA path's logic, checked on the CPU (issue 15): batches of steps without host checks (the
logic of a CUDA graph) never miss a contact and report an overrun; the gather form of the forces
(full lists, per-sphere bond lists, no float atomics) equals the scatter form to rounding; removed
partners are no obstacle; the settings of the GPU path survive a checkpoint."""

from __future__ import annotations

import numpy as np
import pytest

from demcal.dem import BondParameters, Interaction, Material, ModelBuilder, Simulation, box_mesh, plate_mesh
from demcal.errors import DemcalError

TEA = Material("tea", 851.4, 3.3e6, 0.4)
PVC = Material("pvc", 1200.0, 1.8e10, 0.45)
R = 1e-3


def _falling_grid(n_side=6, speed=1.5, skin=None, dt=1e-6, **kw):
    """n_side^2 spheres in two layers falling at `speed` onto a plate (and onto each other)."""
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.add_material(PVC)
    b.set_interaction("tea", "tea", Interaction(0.3, 0.5, 0.05))
    b.set_interaction("tea", "pvc", Interaction(0.3, 0.5, 0.05))
    g = np.stack(np.meshgrid(np.arange(n_side), np.arange(n_side), np.arange(2), indexing="ij"), -1).reshape(-1, 3)
    pos = g * np.array([2.2 * R, 2.2 * R, 2.05 * R]) + np.array([0.0, 0.0, 3 * R])
    vel = np.tile([0.0, 0.0, -speed], (len(g), 1))
    vel[len(g) // 2:, 2] *= 1.3   # the upper layer catches up with the lower one
    b.add_spheres(pos, R, "tea", velocities=vel)
    b.add_wall("plate", plate_mesh("plate", (-0.01, -0.01), (0.03, 0.03), 0.0, "pvc"), material="pvc")
    b.set_domain((-0.02, -0.02, -0.01), (0.04, 0.04, 0.03))
    return Simulation(b.finalize(), dt=dt, skin=skin, **kw)


def test_a_batch_that_overruns_the_skin_is_an_error_not_a_missed_contact():
    # 64 steps of 1 us at 1.5 m/s move a sphere 0.1 mm, past half of a 0.1 mm skin
    sim = _falling_grid(skin=0.1 * R, batched=True, graph_steps=64, fixed_batch=True)
    with pytest.raises(DemcalError, match="contacts may have been missed") as err:
        sim.step(2000)
    assert err.value.field == "graph_steps"


def test_batches_chosen_from_the_speed_never_overrun_and_match_per_step_checks():
    per_step = _falling_grid(skin=0.1 * R)
    batched = _falling_grid(skin=0.1 * R, batched=True, graph_steps=64)
    for sim in (per_step, batched):
        sim.step(3000)   # the layers hit the plate and each other at ~1.5-2 m/s
    # fewer host checks than steps (batches grow while the spheres move slowly) ...
    assert batched.batches < 3000
    # ... and no contact was found late: the same impact as with a check after every step
    np.testing.assert_allclose(batched.positions(), per_step.positions(), rtol=0, atol=1e-3 * R)
    np.testing.assert_allclose(batched.velocities(), per_step.velocities(), rtol=0, atol=1e-3)


def test_slow_beds_run_long_batches():
    sim = _falling_grid(speed=0.0, batched=True, graph_steps=32)
    sim.step(32 * 40)
    assert sim.batches < 100   # almost all batches are 32 steps long


def _dense_bed(force_mode, rolling_model, seed=7, bonded=True, **kw):
    """80 spheres of mixed radii on a jittered lattice in a box, overlapping their neighbours and the
    walls by a few percent, with random velocities and spins, half of them bonded in pairs: every
    kind of contact at once."""
    rng = np.random.default_rng(seed)
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.add_material(PVC)
    b.set_interaction("tea", "tea", Interaction(0.4, 0.6, 0.08))
    b.set_interaction("tea", "pvc", Interaction(0.4, 0.5, 0.05))
    g = np.stack(np.meshgrid(np.arange(4), np.arange(4), np.arange(5), indexing="ij"), -1).reshape(-1, 3)
    n = len(g)
    radii = rng.uniform(0.97, 1.03, n) * R
    pos = (g + 0.5) * 1.96 * R + rng.uniform(-0.03, 0.03, (n, 3)) * R
    b.add_spheres(pos, radii, "tea", velocities=rng.normal(0, 0.05, (n, 3)),
                  angular_velocities=rng.normal(0, 30.0, (n, 3)),
                  body_ids=np.repeat(np.arange(n // 2), 2) if bonded else None)
    if bonded:
        b.add_bonds(np.arange(40).reshape(-1, 2), BondParameters(5e7, 3e7, 1e12, 1e12, 0.5))
    b.add_wall("box", box_mesh("box", (0, 0, 0), (7.8 * R, 7.8 * R, 12 * R), "pvc"), material="pvc")
    return Simulation(b.finalize(), dt=2e-7, force_mode=force_mode, rolling_model=rolling_model,
                      track_energy=True, max_neighbours=4, **kw)


@pytest.mark.parametrize("rolling_model", ["A", "cdt", "C"])
def test_gather_forces_equal_scatter_forces_to_rounding(rolling_model):
    scatter = _dense_bed("scatter", rolling_model)
    gather = _dense_bed("gather", rolling_model)
    assert scatter.contact_count() > 80   # a dense bed: more than one contact per sphere
    assert scatter.contact_count() == gather.contact_count()
    for sim in (scatter, gather):
        sim.step(1)
    f_s, f_g = scatter.forces(), gather.forces()
    scale = np.abs(f_s).max()
    np.testing.assert_allclose(f_g, f_s, rtol=0, atol=2e-6 * scale)
    t_s, t_g = scatter.state.torque.numpy(), gather.state.torque.numpy()
    np.testing.assert_allclose(t_g, t_s, rtol=0, atol=2e-6 * np.abs(t_s).max())
    for sim in (scatter, gather):
        sim.step(300)
    np.testing.assert_allclose(gather.positions(), scatter.positions(), rtol=0, atol=1e-6 * R)
    np.testing.assert_allclose(gather.angular_velocities(), scatter.angular_velocities(), rtol=1e-3, atol=1e-2)
    e_s, e_g = scatter.energies(), gather.energies()
    for key in ("kinetic", "elastic", "dissipated_normal_damping", "dissipated_tangential", "dissipated_rolling",
                "bond_elastic"):
        assert e_g[key] == pytest.approx(e_s[key], rel=1e-4, abs=1e-12 * abs(e_s["total"])), key


def test_gather_pair_forces_obey_newtons_third_law_bit_for_bit():
    # both threads of a pair compute it in the same order: the forces on a free two-sphere
    # system (no walls, no gravity) cancel exactly, whatever the geometry
    rng = np.random.default_rng(3)
    for _ in range(5):
        b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
        b.add_material(TEA)
        b.set_interaction("tea", "tea", Interaction(0.4, 0.6, 0.08))
        x = rng.normal(0, 1, 3)
        x *= 1.85 * R / np.linalg.norm(x)   # 0.05 R overlap
        b.add_spheres([[0, 0, 0], x], [R, 0.9 * R], "tea", velocities=rng.normal(0, 0.1, (2, 3)),
                      angular_velocities=rng.normal(0, 50, (2, 3)))
        sim = Simulation(b.finalize(), dt=1e-7, force_mode="gather", rolling_model="cdt")
        sim.step(3)
        f = sim.state.force.numpy()[:2]
        assert np.any(f != 0) and np.array_equal(f[0], -f[1])


def test_a_removed_partner_is_no_obstacle_before_the_next_rebuild():
    for mode in ("scatter", "gather"):
        b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
        b.add_material(TEA)
        b.set_interaction("tea", "tea", Interaction(0.5, 0.5, 0.0))
        b.add_spheres([[0, 0, 0], [1.9 * R, 0, 0]], R, "tea")
        sim = Simulation(b.finalize(), dt=1e-7, force_mode=mode)
        sim.step(1)
        assert np.abs(sim.forces()[0]).max() > 0
        active = sim.state.active.numpy()
        active[1] = 0   # removed (as a sphere leaving the domain is), the lists not rebuilt yet
        sim.state.active.assign(active)
        sim.step(1)
        assert np.all(sim.state.force.numpy()[0] == 0.0), mode


def test_gpu_path_settings_survive_a_checkpoint_and_a_batched_gather_run_continues_bit_for_bit(tmp_path):
    kw = dict(force_mode="gather", batched=True, graph_steps=16, cell_order=True, per_slot_lists=True,
              track_wall_forces=True)
    sim = _dense_bed(rolling_model="A", **kw)
    sim.step(200)
    sim.save_checkpoint(tmp_path / "gpu.npz")
    sim.step(500)
    again = Simulation.load_checkpoint(tmp_path / "gpu.npz")
    for key, value in kw.items():
        assert getattr(again, key) == value, key
    again.step(500)
    np.testing.assert_array_equal(again.positions(), sim.positions())
    np.testing.assert_array_equal(again.angular_velocities(), sim.angular_velocities())
    np.testing.assert_array_equal(again.wall_force_on("box"), sim.wall_force_on("box"))


def test_wall_forces_are_summed_only_when_asked_for():
    sim = _falling_grid(speed=0.5)
    sim.step(5000)   # the lower layer lands after ~4000 steps
    with pytest.raises(DemcalError, match="track_wall_forces"):
        sim.wall_force_on("plate")
    tracked = _falling_grid(speed=0.5, track_wall_forces=True)
    pushes = []
    for _ in range(25):
        tracked.step(200)
        pushes.append(tracked.wall_force_on("plate")[2])
    assert min(pushes) < 0   # the spheres push the plate down when they land
    np.testing.assert_array_equal(tracked.positions(), sim.positions())


@pytest.mark.parametrize("mode", ["scatter", "gather"])
def test_run_advances_whole_batches(mode):
    sim = _falling_grid(speed=0.0, batched=True, graph_steps=16, force_mode=mode)
    sim.run(250 * sim.dt)   # 250 steps: chunks that are multiples of 16, the last one shorter
    assert sim.step_count == 250


def test_the_measured_skin_widens_in_fast_flow_and_changes_the_trajectory_only_by_rounding():
    runs = {}
    for skin in (0.1 * R, None, 0.8 * R):
        # impacts at 1.5-2 m/s, 20 % of the Rayleigh step: a 0.25 R skin would be rebuilt every ~8 steps
        sim = _falling_grid(skin=skin, dt=1e-5)
        sim.step(300)
        runs[skin] = sim
    measured = runs[None]
    assert measured.skin_factor > 0.25   # widened: rebuilds came more often than every 10 steps
    assert measured.lists.builds < runs[0.1 * R].lists.builds
    for skin in (0.1 * R, 0.8 * R):
        np.testing.assert_allclose(measured.positions(), runs[skin].positions(), rtol=0, atol=1e-3 * R)
        np.testing.assert_allclose(measured.velocities(), runs[skin].velocities(), rtol=0, atol=1e-3)
    # a bed that hardly moves keeps the narrowest skin (the cheapest per step)
    slow = _falling_grid(speed=0.0, dt=1e-5)
    slow.step(300)
    assert slow.skin_factor == 0.25
