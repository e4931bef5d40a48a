"""Rolling friction: deceleration 5 mu_r g / 7 on a plane; a slope steeper than atan(mu_r) rolls;
LIGGGHTS' cdt model acts on the relative spin of a pair (lever R*), EDEM's type A on each sphere's own."""

from __future__ import annotations

import math

import numpy as np
import pytest

from demcal.dem import Interaction, Material, ModelBuilder, Simulation

from dem_helpers import plate_builder, sphere_mass, static_overlap, youngs_star

MAT = Material("rubbery", 1000.0, 5e6, 0.3)
R = 0.005
MU_R = 0.05
G = 9.81


def _rolling_sim(gravity, v0: float, rolling_model: str, divisions: int = 1) -> Simulation:
    b = plate_builder(MAT, Interaction(0.5, 0.6, MU_R), gravity=gravity, size=0.5, divisions=divisions)
    e_star = youngs_star(MAT.youngs_modulus, MAT.poisson_ratio, MAT.youngs_modulus, MAT.poisson_ratio)
    weight = sphere_mass(R, MAT.density) * abs(gravity[2])
    z0 = R - static_overlap(e_star, R, weight)
    # rolling without slip in +x: omega_y = v / R
    b.add_spheres([[0.0, 0.0, z0]], R, MAT.name, velocities=[[v0, 0.0, 0.0]],
                  angular_velocities=[[0.0, v0 / R, 0.0]])
    return Simulation(b.finalize(), rolling_model=rolling_model)


@pytest.mark.parametrize("rolling_model, divisions", [("A", 1), ("C", 1), ("cdt", 1), ("A", 40)],
                         ids=["A", "C", "cdt", "A-across-160-triangle-edges"])
def test_rolling_sphere_decelerates_at_five_sevenths_mu_r_g(rolling_model, divisions):
    # divisions=40: 25 mm triangles, the contact (and its tangential history) passes from
    # triangle to triangle across edges and vertices while the sphere rolls 0.36 m
    sim = _rolling_sim((0.0, 0.0, -G), 0.5, rolling_model, divisions)
    expected = 5.0 * MU_R * G / 7.0
    times, speeds = [], []
    sim.step(int(0.1 / sim.dt))
    while sim.time < 1.0:
        sim.step(100)
        times.append(sim.time)
        speeds.append(sim.velocities()[0, 0])
    slope = np.polyfit(times, speeds, 1)[0]
    assert -slope == pytest.approx(expected, rel=0.02)
    # it really rolls (contact point at rest), it does not slide
    v, w = sim.velocities()[0], sim.angular_velocities()[0]
    assert abs(v[0] - w[1] * R) < 0.01 * v[0]
    # and it comes to rest instead of rolling backwards
    sim.step(int(0.7 / sim.dt))
    assert abs(sim.velocities()[0, 0]) < 1e-3
    assert sim.positions()[0, 0] == pytest.approx(0.5 ** 2 / (2 * expected), rel=0.03)


@pytest.mark.parametrize("rolling_model", ["A", "C", "cdt"])
@pytest.mark.parametrize("slope_deg", [1.5, 2.5, 3.5, 6.0])
def test_slope_steeper_than_atan_mu_r_rolls_gentler_stops(rolling_model, slope_deg):
    # a plate tilted by theta is the same as gravity tilted by theta
    th = math.radians(slope_deg)
    sim = _rolling_sim((G * math.sin(th), 0.0, -G * math.cos(th)), 0.0, rolling_model)
    duration = 0.5
    sim.step(int(0.05 / sim.dt))
    x_start = sim.positions()[0, 0]
    sim.step(int(duration / sim.dt))
    travelled = sim.positions()[0, 0] - x_start
    critical = math.degrees(math.atan(MU_R))   # 2.86 deg
    # rolling down: a = 5/7 g (sin theta - mu_r cos theta)
    accel = 5.0 / 7.0 * G * (math.sin(th) - MU_R * math.cos(th))
    if slope_deg > critical:
        assert travelled > 0.5 * 0.5 * accel * duration ** 2
        assert sim.velocities()[0, 0] == pytest.approx(accel * (duration + 0.05), rel=0.05)
    elif rolling_model == "cdt":
        # cdt's torque is capped by the spin of the previous half step, so a sphere held by it creeps
        # at the spin one step of the friction torque gives: v = R dt (m g sin theta R) / I
        creep = sim.dt * G * math.sin(th) / 0.4
        assert abs(travelled) < 1.5 * creep * duration      # ~20 micrometres in 0.5 s: it stays put
        assert abs(sim.velocities()[0, 0]) < 1.5 * creep
    else:
        assert abs(travelled) < 1e-5        # 10 micrometres: it stays put
        assert abs(sim.velocities()[0, 0]) < 1e-4


def _kinematic(sim: Simulation, index: int, translate: bool = True, rotate: bool = False) -> None:
    for on, arr in ((translate, sim.model.inv_mass), (rotate, sim.model.inv_inertia)):
        if on:
            a = arr.numpy()
            a[index] = 0.0
            arr.assign(a)


def _spinning_on_a_held_sphere(rolling_model: str, omega0: float, bottom_rotates: bool, **sim_kw) -> Simulation:
    """A sphere resting on top of an equal, held sphere (translation fixed; its spin free or held),
    spinning about x; no sliding friction (mu_s = 0), so only rolling friction acts on the spins."""
    b = ModelBuilder(gravity=(0.0, 0.0, -G))
    b.add_material(MAT)
    b.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.0, MU_R))
    e_star = youngs_star(MAT.youngs_modulus, MAT.poisson_ratio, MAT.youngs_modulus, MAT.poisson_ratio)
    weight = sphere_mass(R, MAT.density) * G
    d0 = static_overlap(e_star, R / 2.0, weight)          # R* = R/2 between equal spheres
    b.add_spheres([[0.0, 0.0, 0.0], [0.0, 0.0, 2.0 * R - d0]], R, MAT.name,
                  angular_velocities=[[0.0, 0.0, 0.0], [omega0, 0.0, 0.0]])
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1))
    sim = Simulation(b.finalize(), rolling_model=rolling_model, **sim_kw)
    _kinematic(sim, 0, translate=True, rotate=not bottom_rotates)
    return sim, d0


def _spin_history(sim: Simulation, duration: float, every: int = 5):
    t, w_bottom, w_top = [], [], []
    while sim.time < duration:
        sim.step(every)
        w = sim.angular_velocities()
        t.append(sim.time)
        w_bottom.append(w[0, 0])
        w_top.append(w[1, 0])
    return np.array(t), np.array(w_bottom), np.array(w_top)


def test_cdt_exchanges_spin_of_a_pair_until_it_co_rotates_type_a_stops_each_sphere():
    omega0 = 50.0
    inertia = 0.4 * sphere_mass(R, MAT.density) * R * R
    weight = sphere_mass(R, MAT.density) * G
    # cdt: torque mu_r Fn R* on the relative spin, R* = R/2; the pair ends at omega0/2 each
    # (angular momentum conserved), reached at t = omega0 / (2 mu_r W R* / I)
    sim, d0 = _spinning_on_a_held_sphere("cdt", omega0, bottom_rotates=True)
    rate = MU_R * weight * (R / 2.0) / inertia
    t, wb, wt = _spin_history(sim, 1.6 * omega0 / (2 * rate))
    early = t < 0.8 * omega0 / (2 * rate)
    assert np.polyfit(t[early], wt[early], 1)[0] == pytest.approx(-rate, rel=0.02)
    assert np.polyfit(t[early], wb[early], 1)[0] == pytest.approx(rate, rel=0.02)
    assert wt[-1] == pytest.approx(omega0 / 2, rel=0.01)
    assert wb[-1] == pytest.approx(omega0 / 2, rel=0.01)
    # the relative spin is brought to rest but never reversed
    assert np.all(wt - wb >= -1e-4 * omega0)
    # type A: torque mu_r Fn a on each sphere's OWN spin (a = R - d/2): the top stops, the bottom
    # (no own spin, no sliding friction) is never touched
    sim, d0 = _spinning_on_a_held_sphere("A", omega0, bottom_rotates=True)
    rate_a = MU_R * weight * (R - d0 / 2) / inertia
    t, wb, wt = _spin_history(sim, 1.3 * omega0 / rate_a)
    early = t < 0.8 * omega0 / rate_a
    assert np.polyfit(t[early], wt[early], 1)[0] == pytest.approx(-rate_a, rel=0.02)
    assert np.all(wb == 0.0)
    assert wt[-1] == 0.0
    assert np.all(wt >= 0.0)


def test_cdt_stops_a_small_relative_spin_in_one_step_without_reversing_it():
    # a spin far smaller than one step of the full torque (dt mu_r W R* / I ~ 0.02 rad/s) on a fully
    # held partner: it is brought exactly to rest, not flipped, and stays at rest
    for omega0 in (1e-3, -1e-3):
        sim, _ = _spinning_on_a_held_sphere("cdt", omega0, bottom_rotates=False)
        sim.step(1)
        assert sim.angular_velocities()[1, 0] * omega0 >= 0.0
        assert abs(sim.angular_velocities()[1, 0]) <= 1e-6 * abs(omega0)
        sim.step(200)
        assert abs(sim.angular_velocities()[1, 0]) <= 1e-6 * abs(omega0)
    # without the cap (LIGGGHTS as it is) the full torque flips the spin to -omega0 + dt mu_r W R* / I
    sim, _ = _spinning_on_a_held_sphere("cdt", 1e-3, bottom_rotates=False, rolling_reversal_cap=False)
    sim.step(1)
    inertia = 0.4 * sphere_mass(R, MAT.density) * R * R
    kick = sim.dt * MU_R * sphere_mass(R, MAT.density) * G * (R / 2.0) / inertia
    assert sim.angular_velocities()[1, 0] == pytest.approx(1e-3 - kick, rel=0.01)


def _rigidly_co_rotating_pair(rolling_model: str, omega: float, overlap: float) -> Simulation:
    """Two equal, overlapping spheres on the x axis moving as one rigid body spinning about y
    (v = w x r, both spins w): no relative motion at the contact, no relative spin."""
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(MAT)
    b.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.6, MU_R))
    x = R - overlap / 2.0
    w = np.array([0.0, omega, 0.0])
    pos = np.array([[-x, 0.0, 0.0], [x, 0.0, 0.0]])
    vel = np.cross(w, pos)
    b.add_spheres(pos, R, MAT.name, velocities=vel, angular_velocities=[w, w])
    b.set_domain((-0.1, -0.1, -0.1), (0.1, 0.1, 0.1))
    return Simulation(b.finalize(), rolling_model=rolling_model)


def test_rigidly_co_rotating_pair_feels_no_cdt_torque_but_type_a_torque():
    omega, overlap = 10.0, 0.01 * R
    e_star = youngs_star(MAT.youngs_modulus, MAT.poisson_ratio, MAT.youngs_modulus, MAT.poisson_ratio)
    fn = 4.0 / 3.0 * e_star * math.sqrt(R / 2.0) * overlap ** 1.5     # Hertz, vn = 0: no damping force
    inertia = 0.4 * sphere_mass(R, MAT.density) * R * R
    sim = _rigidly_co_rotating_pair("cdt", omega, overlap)
    sim.step(1)
    np.testing.assert_allclose(sim.angular_velocities()[:, 1], omega, rtol=1e-6)
    sim = _rigidly_co_rotating_pair("A", omega, overlap)
    sim.step(1)
    # type A: each sphere loses dt mu_r Fn a / I of its own spin, a = R - d/2
    expected = omega - sim.dt * MU_R * fn * (R - overlap / 2.0) / inertia
    np.testing.assert_allclose(sim.angular_velocities()[:, 1], expected, rtol=1e-3)
    assert omega - expected > 0.01 * omega      # the difference is not rounding
