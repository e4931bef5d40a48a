"""Prescribed wall translation: a sphere rides a rising plate; a lifted shell drags only by friction."""

from __future__ import annotations

import numpy as np
import pytest

from demcal.dem import Interaction, Material, ModelBuilder, Simulation, cylinder_shell_mesh, plate_mesh

from dem_helpers import plate_builder, sphere_mass, static_overlap, youngs_star

BALL = Material("ball", 1000.0, 5e6, 0.3)
R = 0.005
G = 9.81


def test_sphere_rides_a_rising_plate_at_its_static_overlap():
    b = plate_builder(BALL, Interaction(0.3, 0.5, 0.0), size=0.05)
    e_star = youngs_star(BALL.youngs_modulus, BALL.poisson_ratio, BALL.youngs_modulus, BALL.poisson_ratio)
    d_static = static_overlap(e_star, R, sphere_mass(R, BALL.density) * G)
    b.add_spheres([[0.001, 0.002, R - d_static]], R, BALL.name)
    b.set_domain((-0.05, -0.05, -0.01), (0.05, 0.05, 0.1))   # room for the ride
    sim = Simulation(b.finalize())
    sim.step(200)
    sim.set_wall_velocity("plate", (0.0, 0.0, 0.2))
    overlaps, speeds = [], []
    while sim.time < 0.3:
        sim.step(20)
        if sim.time > 0.15:       # after the start-up bounce has died out
            plate_z = sim.wall_vertices("plate")[:, 2].mean()
            overlaps.append(R - (sim.positions()[0, 2] - plate_z))
            speeds.append(sim.velocities()[0, 2])
    assert np.all(np.abs(np.array(overlaps) / d_static - 1.0) < 0.05)
    assert np.mean(speeds) == pytest.approx(0.2, rel=0.01)
    # the plate moved exactly v t since the velocity was set
    assert sim.wall_offset_of("plate")[2] == pytest.approx(0.2 * (sim.time - 200 * sim.dt), rel=1e-4)


def test_time_varying_wall_velocity_integrates_exactly():
    b = plate_builder(BALL, Interaction(0.3, 0.5, 0.0), size=0.05)
    b.add_spheres([[0.0, 0.0, 0.02]], R, BALL.name)
    sim = Simulation(b.finalize(), dt=1e-4)
    travelled = 0.0
    for k in range(10):                      # a velocity ramp 0.02, 0.04, ... 0.2 m/s, 10 steps each
        v = 0.02 * (k + 1)
        sim.set_wall_velocity("plate", (0.0, 0.0, v))
        sim.step(10)
        travelled += v * 10 * 1e-4
    assert sim.wall_offset_of("plate")[2] == pytest.approx(travelled, rel=1e-6)
    assert sim.wall_vertices("plate")[:, 2] == pytest.approx(np.full(4, travelled), rel=1e-5)


def _lift_column(wall_friction: float) -> tuple[np.ndarray, np.ndarray, float]:
    shell = Material("shell", 1000.0, 5e6, 0.3)
    floor = Material("floor", 1000.0, 5e6, 0.3)
    b = ModelBuilder(gravity=(0.0, 0.0, -G))
    for m in (BALL, shell, floor):
        b.add_material(m)
    b.set_interaction("ball", "ball", Interaction(0.3, 0.5, 0.0))
    b.set_interaction("ball", "shell", Interaction(0.3, wall_friction, 0.0))
    b.set_interaction("ball", "floor", Interaction(0.3, 0.5, 0.0))
    # a hexagonal shell of apothem 0.99 R: every sphere of the column presses on its six faces by
    # 1% of its radius (a finer shell squeezing one sphere would stack up dozens of stiff contacts)
    segments = 6
    r_shell = 0.99 * R / np.cos(np.pi / segments)
    b.add_wall("shell", cylinder_shell_mesh("shell", r_shell, 8 * R, "shell", z_bottom=0.0, segments=segments),
               material="shell")
    b.add_wall("floor", plate_mesh("floor", (-0.02, -0.02), (0.02, 0.02), 0.0, "floor"), material="floor")
    z = np.array([R, 3 * R, 5 * R]) * 0.999
    b.add_spheres(np.column_stack([np.zeros(3), np.zeros(3), z]), R, "ball")
    sim = Simulation(b.finalize())
    sim.step(int(0.02 / sim.dt))
    z0 = sim.positions()[:, 2].copy()
    sim.set_wall_velocity("shell", (0.0, 0.0, 0.2))
    sim.run(0.05)
    return z0, sim.positions()[:, 2], sim.wall_offset_of("shell")[2]


def test_lifted_shell_without_friction_does_not_lift_the_column():
    z0, z1, lift = _lift_column(0.0)
    assert lift == pytest.approx(0.01, rel=1e-3)
    assert np.all(np.abs(z1 - z0) < 0.01 * R)


def test_lifted_shell_with_friction_drags_the_column_up():
    z0, z1, lift = _lift_column(0.5)
    # friction (0.5 x the squeeze force) far exceeds the weight: the spheres move with the shell
    assert np.all(z1 - z0 > 0.9 * lift)


def test_wall_moves_while_the_model_is_empty_and_spheres_then_see_it_there():
    b = plate_builder(BALL, Interaction(0.3, 0.5, 0.0), size=0.05)
    b.reserve(1)
    b.set_domain((-0.05, -0.05, -0.01), (0.05, 0.05, 0.1))
    sim = Simulation(b.finalize(), dt=1e-5)
    sim.set_wall_velocity("plate", (0.0, 0.0, 0.1))
    sim.step(1000)                                   # the plate rises 1 mm with no sphere present
    sim.set_wall_velocity("plate", (0.0, 0.0, 0.0))
    assert sim.wall_vertices("plate")[:, 2] == pytest.approx(np.full(4, 0.001), rel=1e-5)
    # a sphere put exactly on the raised plate (no overlap) stays there: the kernels see the plate at 1 mm
    sim.insert_spheres([[0.0, 0.0, 0.001 + R]], R, BALL.name)
    sim.step(1)
    assert sim.forces()[0, 2] == 0.0
    sim.step(200)
    assert sim.positions()[0, 2] > 0.001 + R - 1e-4     # resting on the plate at 1 mm, not fallen to 0


def test_changing_one_walls_velocity_leaves_every_other_wall_where_it_is():
    """x = x0 + v t for each wall on its own: setting the lid's velocity must not move the plate.

    The engine once put every other moving wall back at the start of its motion for the next
    step: a sphere riding a descending plate then found the plate 0.8 R above where it was."""
    b = plate_builder(BALL, Interaction(0.3, 0.5, 0.0), size=0.05)
    b.add_wall("lid", plate_mesh("lid", (0.03, 0.03), (0.04, 0.04), 0.06, BALL.name), material=BALL.name)
    b.add_spheres([[0.0, 0.0, R]], R, BALL.name)
    b.set_domain((-0.05, -0.05, -0.05), (0.05, 0.05, 0.1))
    sim = Simulation(b.finalize(), dt=1e-5)
    sim.step(2000)                                   # at rest on the plate
    v_plate, v_lid = -0.05, 0.2
    t_plate = sim.time
    sim.set_wall_velocity("plate", (0.0, 0.0, v_plate))
    sim.run(0.08)                                    # the plate has gone down 4 mm; the sphere rides it
    assert sim.velocities()[0, 2] == pytest.approx(v_plate, abs=0.01)
    t_lid = sim.time
    sim.set_wall_velocity("lid", (0.0, 0.0, v_lid))
    # what the next step's contacts see: each wall at x0 + v t (the plate 4 mm down, not back at 0)
    offsets = sim.wall_offset.numpy()
    plate, lid = sim.model.wall_index("plate"), sim.model.wall_index("lid")
    assert offsets[plate, 2] == pytest.approx(v_plate * (sim.time - t_plate), rel=1e-4)
    assert offsets[lid, 2] == 0.0
    sim.step(50)
    # the sphere felt no plate jumping through it: it still rides down at the plate's speed
    assert sim.velocities()[0, 2] == pytest.approx(v_plate, abs=0.01)
    sim.run(0.02)
    assert sim.velocities()[0, 2] == pytest.approx(v_plate, abs=0.01)
    for name, v, t0 in (("plate", v_plate, t_plate), ("lid", v_lid, t_lid)):
        assert sim.wall_offset_of(name)[2] == pytest.approx(v * (sim.time - t0), rel=1e-4)
        assert sim.wall_offset.numpy()[sim.model.wall_index(name), 2] == pytest.approx(v * (sim.time - t0), rel=1e-4)
    assert sim.positions()[0, 2] - sim.wall_offset_of("plate")[2] == pytest.approx(R, rel=0.01)
