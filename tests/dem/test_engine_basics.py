"""Time step refusal, instability diagnosis, insertion, checkpoints, VTU output, energy bookkeeping."""

from __future__ import annotations

import math

import meshio
import numpy as np
import pytest

from demcal.dem import (BondParameters, Interaction, Material, ModelBuilder, Simulation, box_mesh,
                        rayleigh_time_step)
from demcal.errors import DemcalError

from dem_helpers import plate_builder

TEA = Material.from_youngs_modulus("tea", 851.4, 9.24e6, 0.4)
PVC = Material.from_youngs_modulus("pvc", 1380.0, 3.0e9, 0.4)


def _box_builder(n_side: int, radius: float, restitution=0.5, friction=0.5, rolling=0.05, seed=0,
                 speed=0.3, lid=False):
    b = ModelBuilder()
    b.add_material(TEA)
    b.add_material(PVC)
    b.set_interaction("tea", "tea", Interaction(restitution, friction, rolling))
    b.set_interaction("tea", "pvc", Interaction(restitution, friction, rolling))
    spacing = 2.4 * radius
    g = np.stack(np.meshgrid(*[np.arange(n_side)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(seed)
    pos = (g + 0.5) * spacing + rng.uniform(-0.1, 0.1, g.shape) * radius
    vel = rng.normal(0.0, speed, g.shape)
    side = n_side * spacing
    b.add_spheres(pos, radius, "tea", velocities=vel)
    b.add_wall("box", box_mesh("box", (0, 0, 0), (side, side, side * (1.0 if lid else 2.0)), "pvc",
                               open_top=not lid), material="pvc")
    return b


def test_rayleigh_step_is_edem_formula():
    # T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766), G = E / (2 (1 + nu))
    g = 9.24e6 / (2 * 1.4)
    expected = math.pi * 1e-3 * math.sqrt(851.4 / g) / (0.1631 * 0.4 + 0.8766)
    assert rayleigh_time_step(TEA, 1e-3) == pytest.approx(expected, rel=1e-12)
    sim = Simulation(_box_builder(2, 1e-3).finalize())
    assert sim.dt == pytest.approx(0.2 * expected, rel=1e-9)


def test_too_large_explicit_dt_is_refused_with_the_fix():
    model = _box_builder(2, 1e-3).finalize()
    with pytest.raises(DemcalError) as err:
        Simulation(model, dt=1e-4)
    msg = str(err.value)
    assert err.value.field == "dt" and "Rayleigh" in msg and "dt <=" in msg
    Simulation(model, dt=0.4 * rayleigh_time_step(TEA, 1e-3))   # 40% is accepted


def test_nan_and_blow_up_stop_with_a_diagnosis():
    sim = Simulation(_box_builder(2, 1e-3).finalize(), check_every=10)
    v = sim.state.velocity.numpy()
    v[3] = (np.nan, 0.0, 0.0)
    sim.state.velocity.assign(v)
    with pytest.raises(DemcalError, match="NaN"):
        sim.step(20)
    # spheres created deeply overlapping explode: stopped, not integrated into nonsense
    b = ModelBuilder(gravity=(0, 0, 0))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.5, 0.5, 0.0))
    b.add_spheres([[0, 0, 0], [0.0008, 0, 0]], 1e-3, "tea")
    with pytest.raises(DemcalError, match="overlap|m/s"):
        Simulation(b.finalize(), check_every=1).step(50)


def test_insertion_uses_reserved_slots_and_refuses_when_full():
    b = _box_builder(2, 1e-3)
    b.reserve(10)
    sim = Simulation(b.finalize())
    idx = sim.insert_spheres([[0.002, 0.002, 0.008], [0.004, 0.004, 0.008]], 1e-3, "tea")
    assert list(idx) == [8, 9] and sim.n_active == 10
    with pytest.raises(DemcalError, match="reserve"):
        sim.insert_spheres([[0.003, 0.003, 0.009]], 1e-3, "tea")
    sim.step(100)
    assert sim.n_active == 10


def test_spheres_leaving_the_domain_are_deactivated():
    b = plate_builder(TEA, Interaction(0.5, 0.5, 0.0), size=0.01)
    b.add_spheres([[0.0, 0.0, 0.002], [0.02, 0.0, 0.002]], 1e-3, "tea", velocities=[[0, 0, 0], [5.0, 0, 0]])
    b.set_domain((-0.011, -0.011, -0.01), (0.03, 0.011, 0.02))
    sim = Simulation(b.finalize())
    sim.run(0.01)
    assert sim.n_active == 1
    assert sim.positions()[0, 0] == pytest.approx(0.0, abs=1e-4)


def test_same_body_contacts_are_skipped_unless_enabled():
    def run(enabled):
        b = ModelBuilder(gravity=(0, 0, 0))
        b.add_material(TEA)
        b.set_interaction("tea", "tea", Interaction(0.5, 0.5, 0.0))
        b.add_spheres([[0, 0, 0], [0.0019, 0, 0]], 1e-3, "tea", body_ids=[7, 7])
        sim = Simulation(b.finalize(), same_body_contacts=enabled)
        sim.step()
        return sim.forces()[0, 0]
    assert run(False) == 0.0
    assert run(True) < 0.0


def _trajectory_sim(tmp_path=None):
    b = _box_builder(4, 1e-3, restitution=0.3, friction=0.6, rolling=0.1)
    b.reserve(70)
    b.add_wall("lid", box_mesh("lid", (0, 0, 0.03), (0.0096, 0.0096, 0.031), "pvc", open_top=False),
               material="pvc")
    b.add_bonds([[0, 1], [2, 3]], BondParameters(5e9, 3e9, 1.6e9, 1.2e9))
    return Simulation(b.finalize(), rolling_model="A", track_energy=True)


def test_checkpoint_restart_continues_the_same_trajectory(tmp_path):
    sim = _trajectory_sim()
    sim.step(300)
    sim.insert_spheres([[0.005, 0.005, 0.015]], 1e-3, "tea", velocities=[[0.1, 0.0, -0.2]])
    sim.set_wall_velocity("lid", (0.0, 0.0, -0.05))
    sim.step(200)
    path = tmp_path / "run.npz"
    sim.save_checkpoint(path)
    sim.step(700)
    restarted = Simulation.load_checkpoint(path)
    assert restarted.step_count == 500 and restarted.time == pytest.approx(500 * sim.dt)
    restarted.step(700)
    assert restarted.lists.builds > 0
    np.testing.assert_array_equal(restarted.positions(), sim.positions())
    np.testing.assert_array_equal(restarted.angular_velocities(), sim.angular_velocities())
    np.testing.assert_array_equal(restarted.wall_vertices("lid"), sim.wall_vertices("lid"))
    assert restarted.energies()["dissipated_tangential"] == sim.energies()["dissipated_tangential"]


def _bonded_pairs_sim(**kw):
    """A box of 64 spheres moving at random, bonded in pairs (32 two-sphere bodies)."""
    b = ModelBuilder()
    b.add_material(TEA)
    b.add_material(PVC)
    b.set_interaction("tea", "tea", Interaction(0.3, 0.6, 0.1))
    b.set_interaction("tea", "pvc", Interaction(0.3, 0.6, 0.1))
    r, n = 1e-3, 4
    g = np.stack(np.meshgrid(*[np.arange(n)] * 3, indexing="ij"), -1).reshape(-1, 3)
    rng = np.random.default_rng(3)
    pos = (g + 0.5) * 2.1 * r
    pos[:, :2] += rng.uniform(-0.05, 0.05, (len(g), 2)) * r
    b.add_spheres(pos, r, "tea", velocities=rng.normal(0.0, 0.3, g.shape), body_ids=np.arange(len(g)) // 2)
    # consecutive indices are neighbours along z: bond (0, 1), (2, 3), ...
    b.add_bonds(np.arange(len(g)).reshape(-1, 2), BondParameters(5e9, 3e9, 1.6e9, 1.2e9))
    side = n * 2.1 * r
    b.add_wall("box", box_mesh("box", (0, 0, 0), (side, side, 2 * side), "pvc"), material="pvc")
    # the bond springs (k = Sn A ~ 1.6e4 N/m on 3.6 mg) need a step well below the Rayleigh step
    return Simulation(b.finalize(), dt=2e-6, **kw)


def test_bonded_restart_keeps_the_bond_damping_and_continues_bit_for_bit(tmp_path):
    sim = _bonded_pairs_sim(bond_damping_ratio=0.4, bond_local_damping=0.6)
    sim.step(1000)
    path = tmp_path / "bonded.npz"
    sim.save_checkpoint(path)
    sim.step(1500)
    restarted = Simulation.load_checkpoint(path)
    assert (restarted.bond_damping_ratio, restarted.bond_local_damping) == (0.4, 0.6)
    restarted.step(1500)
    np.testing.assert_array_equal(restarted.positions(), sim.positions())
    np.testing.assert_array_equal(restarted.velocities(), sim.velocities())
    np.testing.assert_array_equal(restarted.angular_velocities(), sim.angular_velocities())
    np.testing.assert_array_equal(restarted.state.bond_shear_force.numpy(), sim.state.bond_shear_force.numpy())
    # the settings matter for this trajectory: without them the restart would not continue it
    undamped = Simulation.load_checkpoint(path)
    undamped.bond_damping_ratio = 0.0
    undamped.bond_local_damping = 0.0
    undamped.step(1500)
    assert np.abs(undamped.positions() - sim.positions()).max() > 1e-9


def test_bond_settings_are_checked():
    with pytest.raises(DemcalError, match="bond_damping_ratio"):
        _bonded_pairs_sim(bond_damping_ratio=1.5)
    sim = _bonded_pairs_sim()
    with pytest.raises(DemcalError, match="bond_local_damping"):
        sim.bond_local_damping = 1.0
    assert (sim.bond_damping_ratio, sim.bond_local_damping) == (0.0, 0.0)


def test_checkpoint_errors_name_the_file(tmp_path):
    with pytest.raises(DemcalError, match="does not exist"):
        Simulation.load_checkpoint(tmp_path / "missing.npz")
    bad = tmp_path / "bad.npz"
    bad.write_text("not a checkpoint")
    with pytest.raises(DemcalError, match="not a demcal checkpoint"):
        Simulation.load_checkpoint(bad)


def test_vtu_series_is_readable_by_meshio(tmp_path):
    sim = _trajectory_sim()
    for k in range(3):
        sim.step(50)
        sim.write_vtu(tmp_path, k)
    parts = meshio.read(tmp_path / "particles_000002.vtu")
    np.testing.assert_allclose(parts.points, sim.positions(), rtol=1e-6)
    np.testing.assert_allclose(parts.point_data["radius"], sim.radii())
    assert parts.point_data["velocity"].shape == (sim.n_active, 3)
    walls = meshio.read(tmp_path / "walls_000002.vtu")
    assert walls.cells_dict["triangle"].shape[0] == sum(w.n_faces for w in sim.model.walls)
    pvd = (tmp_path / "particles.pvd").read_text()
    assert pvd.count("<DataSet") == 3 and "particles_000001.vtu" in pvd


def test_progress_hook_and_stop_when():
    sim = Simulation(_box_builder(2, 1e-3).finalize())
    seen = []
    sim.run(200 * sim.dt, progress=seen.append, check_every=50)
    assert [p.step_count for p in seen] == [50, 100, 150, 200]
    assert seen[-1].simulated_time == pytest.approx(200 * sim.dt) and seen[-1].eta_seconds == 0.0
    assert all(p.steps_per_second > 0 and p.n_active == 8 for p in seen)
    sim.run(1.0, stop_when=lambda s: s.step_count >= 260, check_every=20)
    assert sim.step_count == 260


@pytest.mark.parametrize("restitution, friction, rolling, tolerance", [
    (0.4, 0.0, 0.0, 0.03),    # normal damping only
    (1.0, 0.5, 0.1, 0.03),    # Coulomb friction and rolling friction only
    (0.4, 0.5, 0.1, 0.03),    # all together
], ids=["damping", "friction+rolling", "all"])
def test_energy_bookkeeping_closes(restitution, friction, rolling, tolerance):
    # the mechanical energy the bed loses reappears as the dissipated energy that the kernels count
    sim = Simulation(_box_builder(4, 1e-3, restitution=restitution, friction=friction, rolling=rolling,
                                  lid=True).finalize(), track_energy=True, rayleigh_fraction=0.05)
    sim.step(1)
    e0 = sim.energies()
    sim.step(16000)
    e1 = sim.energies()
    lost = e0["mechanical"] - e1["mechanical"]
    dissipated = sum(e1[k] - e0[k] for k in ("dissipated_normal_damping", "dissipated_tangential",
                                             "dissipated_rolling"))
    assert lost > 0.5 * e0["kinetic"]          # the bed really lost energy
    assert dissipated == pytest.approx(lost, rel=tolerance)
    if restitution < 1 and friction == 0:
        assert e1["dissipated_normal_damping"] > 0.99 * dissipated
    elif restitution == 1:
        assert e1["dissipated_normal_damping"] == 0.0
        assert e1["dissipated_tangential"] > 0 and e1["dissipated_rolling"] > 0


def test_energy_bookkeeping_of_one_oblique_impact_is_exact():
    # a damped, sliding 45-degree impact on a wall: kinetic energy lost = damping + friction work
    al = Material.from_youngs_modulus("al_alloy", 2700.0, 70e9, 0.33)
    b = plate_builder(al, Interaction(0.5, 0.3, 0.0), gravity=(0.0, 0.0, 0.0), size=0.01)
    r, v = 2.5e-3, 3.9
    b.add_spheres([[0.0, 0.0, r * 1.0001]], r, "al_alloy", velocities=[[v / math.sqrt(2), 0.0, -v / math.sqrt(2)]])
    sim = Simulation(b.finalize(), dt=2e-8, track_energy=True)
    sim.step(1200)
    e = sim.energies()
    assert sim.velocities()[0, 2] > 0 and e["elastic"] == 0.0          # it has left the wall
    lost = 0.5 * sim.masses()[0] * v * v - e["kinetic"] - e["rotational"]
    assert e["dissipated_normal_damping"] + e["dissipated_tangential"] == pytest.approx(lost, rel=0.005)
    assert e["dissipated_tangential"] > 0.2 * lost


@pytest.mark.slow
def test_energy_is_conserved_without_damping_and_friction():
    # e = 1, mu_s = mu_r = 0: 1,000 spheres in a closed box keep their total energy within 0.5% over 1e5 steps
    sim = Simulation(_box_builder(10, 1e-3, restitution=1.0, friction=0.0, rolling=0.0, speed=0.3,
                                  lid=True).finalize(), track_energy=True)
    sim.step(1)
    e0 = sim.energies()["mechanical"]
    worst = 0.0
    for _ in range(100):
        sim.step(1000)
        worst = max(worst, abs(sim.energies()["mechanical"] / e0 - 1.0))
    assert sim.step_count == 100_001
    assert worst < 0.005


def _make_kinematic(sim: Simulation, index: int, translate: bool = True, rotate: bool = True) -> None:
    """Inverse mass / inertia 0 = a kinematic sphere (held, or moving at its set velocity)."""
    for on, arr in ((translate, sim.model.inv_mass), (rotate, sim.model.inv_inertia)):
        if on:
            a = arr.numpy()
            a[index] = 0.0
            arr.assign(a)


def test_zero_inverse_mass_holds_a_sphere_under_gravity():
    # sphere 0 is clamped in mid-air, sphere 1 (far away) falls freely: z = z0 - g t^2 / 2
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.5, 0.5, 0.05))
    r = 1e-3
    b.add_spheres([[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]], r, "tea")
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.2))
    sim = Simulation(b.finalize(), dt=1e-5)
    _make_kinematic(sim, 0)
    sim.step(10_000)
    x, v = sim.positions(), sim.velocities()
    np.testing.assert_array_equal(x[0], [0.0, 0.0, np.float32(0.1)])
    np.testing.assert_array_equal(v[0], 0.0)
    t = sim.time
    # leapfrog from rest: z_n = z0 - g dt^2 n (n+1) / 2 (exact for constant g; float32 positions
    # accumulate ~1e-5 m of rounding over 10^4 steps)
    n = sim.step_count
    assert x[1, 2] == pytest.approx(0.1 - 9.81 * sim.dt ** 2 * n * (n + 1) / 2, abs=1e-5)
    assert v[1, 2] == pytest.approx(-9.81 * t, rel=1e-4)


def test_clamped_sphere_carries_a_resting_one_with_its_weight():
    # a sphere resting on a clamped one settles at the Hertz static overlap (W = 4/3 E* sqrt(R*) d^1.5)
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.2, 0.5, 0.05))
    r = 2e-3
    b.add_spheres([[0.0, 0.0, 0.0], [0.0, 0.0, 2 * r]], r, "tea")
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1))
    sim = Simulation(b.finalize())
    _make_kinematic(sim, 0)
    sim.run(0.2)
    weight = 4.0 / 3.0 * math.pi * r ** 3 * TEA.density * 9.81
    e_star = 1.0 / (2 * (1 - TEA.poisson_ratio ** 2) / TEA.youngs_modulus)
    overlap = (weight / (4.0 / 3.0 * e_star * math.sqrt(r / 2))) ** (2.0 / 3.0)
    x = sim.positions()
    assert x[0, 2] == 0.0
    assert 2 * r - (x[1, 2] - x[0, 2]) == pytest.approx(overlap, rel=0.01)


def test_energies_are_finite_with_a_rotation_kinematic_sphere():
    # sphere 0 has zero inverse inertia and a set spin (a driven roller), sphere 1 falls freely
    b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
    b.add_material(TEA)
    b.set_interaction("tea", "tea", Interaction(0.5, 0.5, 0.05))
    r = 1e-3
    b.add_spheres([[0.0, 0.0, 0.1], [0.05, 0.0, 0.1]], r, "tea", angular_velocities=[[0.0, 0.0, 10.0], [0.0, 0.0, 0.0]])
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.2))
    sim = Simulation(b.finalize(), dt=1e-5, track_energy=True)
    _make_kinematic(sim, 0)
    _make_kinematic(sim, 1, translate=False, rotate=True)   # both rotation-kinematic, 1 falls
    sim.step(1000)
    e = sim.energies()
    assert all(math.isfinite(val) for val in e.values()), e
    m = 4.0 / 3.0 * math.pi * r ** 3 * TEA.density
    # the held spinner: 1/2 (2/5 m r^2) w^2 with its solid-sphere inertia; the faller: 1/2 m (g t)^2
    assert e["rotational"] == pytest.approx(0.5 * 0.4 * m * r * r * 100.0, rel=1e-5)
    assert e["kinetic"] == pytest.approx(0.5 * m * (9.81 * sim.time) ** 2, rel=1e-3)
    np.testing.assert_array_equal(sim.positions()[0], [0.0, 0.0, np.float32(0.1)])


def test_progress_true_draws_a_rich_bar_on_a_terminal_and_nothing_elsewhere(monkeypatch, capfd):
    """run(progress=True): a rich bar of simulated time on a terminal; silent in a log or pipe, same steps."""
    import io

    import rich.console

    quiet = Simulation(_box_builder(2, 1e-3).finalize())
    quiet.run(200 * quiet.dt, progress=True, check_every=50)   # pytest's stderr is not a terminal
    assert quiet.step_count == 200
    out, err = capfd.readouterr()
    assert out == "" and err == ""

    screen = io.StringIO()
    real_console = rich.console.Console
    monkeypatch.setattr(rich.console, "Console",
                        lambda **kw: real_console(file=screen, force_terminal=True, width=120))
    shown = Simulation(_box_builder(2, 1e-3).finalize())
    shown.run(200 * shown.dt, progress=True, check_every=50)
    assert shown.step_count == 200
    np.testing.assert_array_equal(shown.positions(), quiet.positions())
    drawn = screen.getvalue()
    assert "s simulated" in drawn and "steps/s" in drawn and "ETA" in drawn
    assert "ProgressInfo" not in drawn
