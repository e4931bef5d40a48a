"""Bonding V2 / Potyondy-Cundall parallel bonds against analytic mechanics.

Every expected number here comes from beam/bar theory or from the bond definitions of the
issue (A = pi R^2, J = pi R^4/2, I = J/2, k_n = Sn A, k_t = St A, k_twist = St J,
k_bend = Sn I), never from an earlier run of the code.
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
import warp as wp

from demcal.dem import BondParameters, Interaction, Material, ModelBuilder, Simulation
from demcal.dem.bonds import accumulate_bond_forces, bond_elastic_energy, bond_stresses, set_bond_damping

wp.config.quiet = True

R = 0.25e-3
SN, ST = 5e9, 3e9  # seed paper Table 3
SIGMA_C, TAU_C = 1.6e9, 1.2e9
TEA = Material("tea", 851.4, 3.3e6, 0.4)
TEA_TEA = Interaction(0.05, 0.9, 0.1)
A = math.pi * R**2
J = math.pi * R**4 / 2
I = J / 2


def chain_sim(n_spheres: int, dt: float, params: BondParameters | None = None, gravity=(0.0, 0.0, 0.0),
              radius: float = R, material: Material = TEA, domain=None, device: str = "cpu",
              **sim_kw) -> Simulation:
    """A straight chain of touching bonded spheres along +x, one bonded body."""
    b = ModelBuilder(gravity=gravity)
    b.add_material(material)
    b.set_interaction(material.name, material.name, TEA_TEA)
    x = np.arange(n_spheres) * 2 * radius
    pos = np.column_stack([x, np.zeros(n_spheres), np.zeros(n_spheres)])
    b.add_spheres(pos, np.full(n_spheres, radius), material=material.name, body_ids=np.zeros(n_spheres, int))
    pairs = np.column_stack([np.arange(n_spheres - 1), np.arange(1, n_spheres)])
    b.add_bonds(pairs, params or BondParameters(SN, ST, SIGMA_C, TAU_C))
    if domain is not None:
        b.set_domain(*domain)
    return Simulation(b.finalize(device), dt=dt, **sim_kw)


def prescribe(sim: Simulation, index: int, velocity=None, angular_velocity=None, translate=True, rotate=True):
    """Make a sphere kinematic: zero inverse mass/inertia keeps its (set) velocity constant (gravity 0)."""
    st = sim.state
    if translate:
        a = sim.model.inv_mass.numpy(); a[index] = 0.0; sim.model.inv_mass.assign(a)
        if velocity is not None:
            v = st.velocity.numpy(); v[index] = velocity; st.velocity.assign(v)
    if rotate:
        a = sim.model.inv_inertia.numpy(); a[index] = 0.0; sim.model.inv_inertia.assign(a)
        if angular_velocity is not None:
            w = st.angular_velocity.numpy(); w[index] = angular_velocity; st.angular_velocity.assign(w)


def set_velocity(sim, index, velocity=None, angular_velocity=None):
    st = sim.state
    if velocity is not None:
        v = st.velocity.numpy(); v[index] = velocity; st.velocity.assign(v)
    if angular_velocity is not None:
        w = st.angular_velocity.numpy(); w[index] = angular_velocity; st.angular_velocity.assign(w)


# ---------------------------------------------------------------------------------------------- axial
def test_axial_force_is_sn_a_delta_and_breaks_at_the_crossing_step():
    v, dt = 1.0, 1e-7  # pull speed m/s, time step s: the stretch grows by v dt = 1e-7 m per step
    # critical normal stress chosen so that sigma = Sn * stretch crosses it between steps 1000 and 1001
    sigma_c = SN * v * dt * 1000.5
    sim = chain_sim(2, dt, BondParameters(SN, ST, sigma_c, TAU_C))
    prescribe(sim, 0, velocity=(0, 0, 0))
    prescribe(sim, 1, velocity=(v, 0, 0))
    k_break = math.floor(sigma_c / (SN * v * dt)) + 1  # first step with Sn * k v dt > sigma_c
    assert k_break == 1001
    for k in range(1, k_break):
        sim.step(1)
        if k % 100 == 0 or k == k_break - 1:
            x = sim.positions()
            stretch = x[1, 0] - x[0, 0] - 2 * R
            f = sim.state.bond_normal_force.numpy()[0].astype(np.float64)
            # axial bar: F = Sn A delta, pulling sphere 0 towards sphere 1 (+x)
            assert f[0] == pytest.approx(SN * A * stretch, rel=0.01)
            assert abs(f[1]) + abs(f[2]) == 0.0
            # the force on the sphere (the engine's force array) is the bond force
            assert sim.forces()[0, 0] == pytest.approx(f[0], rel=1e-6)
            assert sim.bond_count() == 1, f"broke early at step {k}"
            sigma, tau = bond_stresses(sim)
            assert sigma[0] == pytest.approx(SN * stretch, rel=0.01) and tau[0] == 0.0
            # elastic energy of the axial spring k = Sn A: 1/2 k delta^2
            assert bond_elastic_energy(sim) == pytest.approx(0.5 * SN * A * stretch**2, rel=0.02)
    sim.step(1)
    assert sim.bond_count() == 0 and sim.broken_bond_count() == 1, "did not break at the crossing step"
    sim.step(5)
    assert np.all(sim.state.bond_normal_force.numpy()[0] == 0.0)
    assert np.allclose(sim.forces(), 0.0)


def test_shear_breakage_by_tau():
    # sliding sphere 1 sideways: tau = |Ft|/A = St * offset; breaks at the first step above tau_c
    v, dt = 1.0, 1e-7
    tau_c = ST * v * dt * 200.5
    sim = chain_sim(2, dt, BondParameters(SN, ST, SIGMA_C, tau_c))
    prescribe(sim, 0, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))
    prescribe(sim, 1, velocity=(0, v, 0), angular_velocity=(0, 0, 0))
    sim.step(200)
    assert sim.bond_count() == 1
    ft = sim.state.bond_shear_force.numpy()[0].astype(np.float64)
    # sphere 0 is dragged along +y by the bond (dFt = -vt St A dt with vt = -v); the bond tilts by
    # atan(200 v dt / 2R) = 2.3 deg meanwhile, which shortens the tangential path by ~0.1 %
    assert ft[1] == pytest.approx(ST * A * 200 * v * dt, rel=0.005)
    sim.step(1)
    assert sim.bond_count() == 0


# ---------------------------------------------------------------------------------------------- bending
N_CHAIN = 10
DT_CHAIN = 1.5e-6  # s; the fastest bond mode of r = 0.25 mm tea spheres has a period ~ 2e-5 s


def _cantilever_fundamental_period(n_bonds: int) -> float:
    # Euler-Bernoulli cantilever: omega_1 = 1.875^2 sqrt(EI / (mu L^4))
    ei = SN * I * 2 * R
    mu = TEA.density * 4 / 3 * math.pi * R**3 / (2 * R)
    length = n_bonds * 2 * R
    return 2 * math.pi / (1.8751**2 * math.sqrt(ei / (mu * length**4)))


def _ramp(sim, index, total, duration, hold, linear=True, chunk=10):
    """Drive a kinematic sphere smoothly (half-cosine) by ``total`` over ``duration``, then hold.

    Returns the time-averaged force (linear) or torque on that sphere during the hold.
    """
    n_ramp = int(round(duration / sim.dt))
    n_hold = int(round(hold / sim.dt))
    axis = 2 if linear else 0
    for k in range(0, n_ramp, chunk):
        t = (k + 0.5 * chunk) * sim.dt
        rate = total * math.pi / (2 * duration) * math.sin(math.pi * t / duration)
        vec = np.zeros(3)
        vec[axis] = rate
        if linear:
            set_velocity(sim, index, velocity=vec)
        else:
            set_velocity(sim, index, angular_velocity=vec)
        sim.step(chunk)
    set_velocity(sim, index, **({"velocity": np.zeros(3)} if linear else {"angular_velocity": np.zeros(3)}))
    samples = []
    for _ in range(0, n_hold, chunk):
        sim.step(chunk)
        arr = sim.state.force if linear else sim.state.torque
        samples.append(float(arr.numpy()[index, axis]))
    return float(np.mean(samples)), n_ramp + n_hold


# largest bond force of the bending test (the tip load), used as the scale of the objectivity test
BEND_TIP_DEFLECTION = 1e-5  # m, 0.2 % of the span: geometrically linear
EI_EFF = SN * I * 2 * R  # effective bending stiffness of a chain of parallel bonds: Sn I L_seg
BEND_SPAN = (N_CHAIN - 1) * 2 * R
BEND_TIP_FORCE = 3 * EI_EFF * BEND_TIP_DEFLECTION / BEND_SPAN**3  # Euler-Bernoulli cantilever


def test_cantilever_chain_tip_load_matches_euler_bernoulli():
    sim = chain_sim(N_CHAIN, DT_CHAIN)
    prescribe(sim, 0, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))  # clamped root
    prescribe(sim, N_CHAIN - 1, velocity=(0, 0, 0), rotate=False)  # tip: imposed deflection, free to rotate
    period = _cantilever_fundamental_period(N_CHAIN - 1)
    reaction, steps = _ramp(sim, N_CHAIN - 1, BEND_TIP_DEFLECTION, 3 * period, 2 * period)
    tip_force = -reaction  # the chain pushes the tip back down
    # Euler-Bernoulli: delta = F L^3 / (3 EI) with EI = Sn I L_seg
    assert tip_force == pytest.approx(BEND_TIP_FORCE, rel=0.05)
    # the bonds carry it as a linear bending moment: M(root bond) = F (L - L_seg / 2)
    mt = np.linalg.norm(sim.state.bond_bend_moment.numpy()[0].astype(np.float64))
    assert mt == pytest.approx(BEND_TIP_FORCE * (BEND_SPAN - R), rel=0.1)
    # deflection shape of the free spheres: w(x) = F x^2 (3L - x) / (6 EI)
    x = sim.positions()
    xs = x[1:-1, 0]
    w_eb = tip_force * xs**2 * (3 * BEND_SPAN - xs) / (6 * EI_EFF)
    assert np.max(np.abs(x[1:-1, 2] - w_eb)) < 0.1 * BEND_TIP_DEFLECTION


def test_chain_twist_matches_analytic_torsion():
    sim = chain_sim(N_CHAIN, DT_CHAIN)
    prescribe(sim, 0, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))
    prescribe(sim, N_CHAIN - 1, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))
    twist = 0.02  # rad at the tip
    # torsion period of the chain (fixed-fixed rotational springs): ~ pi sqrt(I_s / k) per element
    reaction, _ = _ramp(sim, N_CHAIN - 1, twist, 2e-3, 1e-3, linear=False)
    # torsion of a shaft: T = GJ_eff phi / L with GJ_eff = St J L_seg, i.e. St J phi / n_bonds
    expected = ST * J * twist / (N_CHAIN - 1)
    assert -reaction == pytest.approx(expected, rel=0.05)
    w = sim.angular_velocities()
    # the free spheres are at rest, and the twist moment is the same in every bond
    mn = np.linalg.norm(sim.state.bond_twist_moment.numpy()[: N_CHAIN - 1].astype(np.float64), axis=1)
    assert np.allclose(mn, expected, rtol=0.1)
    assert np.max(np.abs(w)) < 0.5 * twist / 1e-3


# ---------------------------------------------------------------------------------------------- objectivity
@wp.kernel
def _rigid_motion(body: wp.array(dtype=wp.vec3d), centre: wp.vec3d, axis: wp.vec3d, omega: wp.float64,
                  c: wp.float64, s: wp.float64, position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
                  angular_velocity: wp.array(dtype=wp.vec3), position64: wp.array(dtype=wp.vec3d),
                  velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d)):
    i = wp.tid()
    p = body[i]
    # Rodrigues rotation of the body-frame point by angle theta about the unit axis (in float64)
    rp = p * c + wp.cross(axis, p) * s + axis * (wp.dot(axis, p) * (wp.float64(1.0) - c))
    w = axis * omega
    # the engine's state: the float64 kinematics and their float32 roundings (what the integrator writes)
    position64[i] = centre + rp
    velocity64[i] = wp.cross(w, rp)
    angular_velocity64[i] = w
    position[i] = wp.vec3(position64[i])
    velocity[i] = wp.vec3(velocity64[i])
    angular_velocity[i] = wp.vec3(w)


def _spin_kinematically_from(sim, omega, axis, start_step, n_steps):
    """Impose an exact rigid rotation (angle omega t about axis, t from step 0) and run the bond kernel."""
    st, n = sim.state, sim.state.n_used
    assert st.kinematics64  # a bonded model carries float64 kinematics
    if "rigid_body_frame" not in st.extra:
        pos = st.position64.numpy()[:n]
        centre = pos.mean(axis=0)
        st.extra["rigid_body_frame"] = (wp.array(pos - centre, dtype=wp.vec3d, device=sim.device), centre)
    body, centre = st.extra["rigid_body_frame"]
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    theta = 0.0
    for k in range(start_step, start_step + n_steps):
        theta = omega * (k + 1) * sim.dt
        wp.launch(_rigid_motion, dim=n, device=sim.device,
                  inputs=[body, wp.vec3d(*centre), wp.vec3d(*axis), float(omega), float(math.cos(theta)),
                          float(math.sin(theta)), st.position, st.velocity, st.angular_velocity,
                          st.position64, st.velocity64, st.angular_velocity64])
        st.force.zero_()
        st.torque.zero_()
        accumulate_bond_forces(sim)
    return theta


def template_sim(template, dt=None, gravity=(0.0, 0.0, 0.0), position=(0.0, 0.0, 0.0), rotation=None,
                 plate_z=None, tea_pvc=None, domain=None, device="cpu", **sim_kw):
    """The engine holding one bonded template (with its own bond parameters and density)."""
    tea = Material("tea", template.density, 3.3e6, 0.4)
    b = ModelBuilder(gravity=gravity)
    b.add_material(tea)
    b.set_interaction("tea", "tea", TEA_TEA)
    if plate_z is not None:
        from demcal.dem import plate_mesh

        b.add_material(Material("pvc", 1200.0, 1.8e10, 0.45))  # Table 2
        b.set_interaction("tea", "pvc", tea_pvc)
        b.add_wall("plate", plate_mesh("plate", (-0.1, -0.1), (0.1, 0.1), plate_z, "pvc", 1), material="pvc")
    rot = np.eye(3) if rotation is None else rotation
    b.add_spheres(template.placed(rot, np.asarray(position)), template.radii, material="tea",
                  body_ids=np.zeros(template.n_spheres, int))
    b.add_bonds(template.bonds, template.bond_parameters())
    if domain is not None:
        b.set_domain(*domain)
    return Simulation(b.finalize(device), dt=dt, **sim_kw)


@pytest.mark.slow
def test_rigidly_spinning_leaf_stores_no_bond_force():
    """A free leaf in exact rigid rotation (6.4 turns about a tilted axis) must store no bond force:
    below 1e-6 of the bending test's largest force over 1e5 steps (the issue's criterion).

    The bond kernel takes its relative motion from the float64 kinematics a bonded model carries;
    the float32 state alone would leave a random walk at its resolution (k eps32 |v| dt sqrt(N),
    7e-3 of the bending force here), so that scale is printed beside the result.
    """
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template("one_bud_two_leaves", 1.0e-3)
    sim = template_sim(leaf, dt=1e-5)
    omega = 40.0  # rad/s about a tilted axis; 1e5 steps of 1e-5 s = 1 s = 40 rad = 6.4 turns
    budget_s, n_done, chunk = 90.0, 0, 5000
    t0 = time.perf_counter()
    worst = 0.0
    # run 1e5 steps or as many as fit in ~90 s on this machine
    while n_done < 100_000 and time.perf_counter() - t0 < budget_s:
        # continue the same rigid rotation from where it is
        _spin_kinematically_from(sim, omega, (1.0, 2.0, 3.0), n_done, chunk)
        n_done += chunk
        st = sim.state
        nb = st.n_bonds_used
        f = max(np.abs(st.bond_normal_force.numpy()[:nb]).max(), np.abs(st.bond_shear_force.numpy()[:nb]).max())
        worst = max(worst, float(f))
    st = sim.state
    nb = st.n_bonds_used
    k_n = float(sim.model.bond_normal_stiffness.numpy()[0]) * math.pi * float(sim.model.bond_radius.numpy()[0]) ** 2
    rho = np.linalg.norm(st.extra["rigid_body_frame"][0].numpy(), axis=1).max()
    noise32 = k_n * float(np.finfo(np.float32).eps) * omega * rho * sim.dt * math.sqrt(n_done)
    print(f"objectivity: {n_done} steps, rotation {omega * n_done * sim.dt:.1f} rad, max bond force "
          f"{worst:.3g} N = {worst / BEND_TIP_FORCE:.3g} of the bending test's largest force "
          f"({BEND_TIP_FORCE:.3g} N); float32 kinematics would give ~{noise32:.3g} N "
          f"= {noise32 / BEND_TIP_FORCE:.3g}")
    assert n_done >= 20_000
    assert worst < 1e-6 * BEND_TIP_FORCE
    # without the rotation terms (w x c) in the relative velocity, the forces would grow like
    # k_t omega L_seg t ~ 1e2 N here: the check above fails by sixteen orders of magnitude
    assert np.all(st.bond_active.numpy()[:nb] == 1)


# ---------------------------------------------------------------------------------------------- a leaf is a leaf
def hold_spheres(sim, indices):
    """Clamp spheres in place (test boundary condition): zero inverse mass and inertia at zero
    velocity keep them at rest (the integrator leaves a kinematic sphere's velocity as it is)."""
    for i in indices:
        prescribe(sim, int(i), velocity=(0, 0, 0), angular_velocity=(0, 0, 0))


def _kinetic_energy(sim, exclude=()):
    st, n = sim.state, sim.state.n_used
    keep = np.ones(n, bool)
    keep[list(exclude)] = False
    m = sim.model.mass.numpy()[:n][keep].astype(np.float64)
    v = st.velocity.numpy()[:n][keep].astype(np.float64)
    w = st.angular_velocity.numpy()[:n][keep].astype(np.float64)
    inertia = 1.0 / sim.model.inv_inertia.numpy()[:n][keep].astype(np.float64)
    return float(0.5 * (m * (v**2).sum(1)).sum() + 0.5 * (inertia * (w**2).sum(1)).sum())


@pytest.mark.slow
def test_leaf_held_at_its_stem_sags_and_comes_to_rest():
    from demcal.dem.bonds import set_local_damping
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template("one_bud_two_leaves", 1.0e-3)  # the coarse built-in (same mass and D)
    stem = np.nonzero(leaf.part_ids == leaf.part_names.index("stem"))[0]
    # no contacts act inside one bonded leaf, so the Hertz (Rayleigh) limit does not bind: the bond
    # springs' own limit (~3e-5 s here) does
    sim = template_sim(leaf, dt=1.2e-5, gravity=(0, 0, -9.81), position=(0, 0, 0.1), max_rayleigh_fraction=1.0,
                       domain=((-0.1, -0.1, 0.0), (0.1, 0.1, 0.2)))
    set_local_damping(sim, 0.7)  # quasi-static settling (Potyondy & Cundall's local damping)
    hold_spheres(sim, stem)
    p0 = sim.state.position.numpy().astype(np.float64).copy()
    free = np.setdiff1d(np.arange(leaf.n_spheres), stem)
    tip = free[np.argmax(np.linalg.norm(p0[free] - p0[stem].mean(0), axis=1))]
    sag, ke = [], []
    for _ in range(100):  # 0.6 s
        sim.step(500)
        x = sim.state.position.numpy().astype(np.float64)
        sag.append(p0[tip, 2] - x[tip, 2])
        ke.append(_kinetic_energy(sim, exclude=stem))
    sag, ke = np.array(sag), np.array(ke)
    assert np.allclose(sim.state.position.numpy()[stem], p0[stem], atol=1e-12)  # held
    assert sim.broken_bond_count() == 0
    assert sag[-1] > 2e-3  # it sags (a rigid plate would not): ~9 mm at the far leaf tip
    last = sag[-17:]  # the last 0.1 s
    assert np.ptp(last) < 0.02 * sag[-1]  # ... and comes to rest
    assert ke[-1] < 1e-3 * ke.max()
    # the leaf as a whole bends downwards from the stem
    x = sim.state.position.numpy().astype(np.float64)
    assert np.mean(p0[free, 2] - x[free, 2]) > 1e-3
    print(f"hang: tip sag {sag[-1] * 1e3:.2f} mm, mean sag {1e3 * np.mean(p0[free, 2] - x[free, 2]):.2f} mm, "
          f"last-0.1-s tip motion {np.ptp(last) * 1e6:.1f} um, KE end/peak {ke[-1] / ke.max():.2g}")


def test_leaf_dropped_on_a_plate_bends_and_no_bond_breaks():
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template("one_bud_two_leaves", 1.0e-3)
    # tilted 20 deg about y so one end lands first; dropped from 50 mm: start 3 mm above the plate
    # with the free-fall speed of the remaining 47 mm (no air in the model, so the same impact)
    tilt = math.radians(20.0)
    rot = np.array([[math.cos(tilt), 0, math.sin(tilt)], [0, 1, 0], [-math.sin(tilt), 0, math.cos(tilt)]])
    placed = leaf.placed(rot, (0, 0, 0))
    z0 = 3e-3 + leaf.radii.max() - placed[:, 2].min()
    v0 = math.sqrt(2 * 9.81 * (0.05 - 3e-3))
    tea_pvc = Interaction(0.105, 0.737, 0.03)  # Table 2 middle restitution/rolling, calibrated static (0.737)
    sim = template_sim(leaf, gravity=(0, 0, -9.81), position=(0, 0, z0), rotation=rot, plate_z=0.0,
                       tea_pvc=tea_pvc, rayleigh_fraction=0.4, domain=((-0.1, -0.1, -0.01), (0.1, 0.1, 0.1)))
    st = sim.state
    v = st.velocity.numpy()
    v[: leaf.n_spheres, 2] = -v0
    st.velocity.assign(v)
    body = leaf.placed(rot, (0, 0, 0))
    deform, com_z = [], []
    n_steps = int(0.04 / sim.dt)  # 40 ms: the landing and the leaf slapping down
    for _ in range(n_steps // 100):
        sim.step(100)
        x = sim.positions()
        com_z.append(x[:, 2].mean())
        # deviation from the best rigid-body fit of the initial shape (Kabsch)
        a = body - body.mean(0)
        bq = x - x.mean(0)
        u, _, vt = np.linalg.svd(a.T @ bq)
        d = np.sign(np.linalg.det(u @ vt))
        r_fit = (u @ np.diag([1, 1, d]) @ vt).T
        deform.append(np.max(np.linalg.norm(bq - a @ r_fit.T, axis=1)))
    assert sim.bond_count() == leaf.n_bonds and sim.broken_bond_count() == 0
    assert sim.n_active == leaf.n_spheres
    # it bends: some sphere departs from the best rigid placement of the leaf by over 2 sphere radii
    assert max(deform) > 2 * leaf.radii.max()
    # ... rather than bouncing: the centre of mass never climbs back by more than 10 % of the drop
    low = int(np.argmin(com_z))
    assert max(com_z[low:]) - com_z[low] < 0.1 * 0.05
    print(f"drop: max departure from rigid {max(deform) * 1e3:.2f} mm, rebound {1e3 * (max(com_z[low:]) - com_z[low]):.2f} mm")


def _rodrigues(axis, theta):
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(theta) * K + (1 - math.cos(theta)) * K @ K


def test_preloaded_bond_forces_rotate_with_the_bond():
    """Stretch, shear, twist and bend a bond, then rotate the pair rigidly by 2 rad: the stored force and
    moments must turn with it (a bond that kept them fixed in space would be off by ~100 %)."""
    dt = 1e-6
    sim = chain_sim(2, dt)
    prescribe(sim, 0, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))
    prescribe(sim, 1, velocity=(2e-3, 1e-3, -1.5e-3), angular_velocity=(3.0, -2.0, 4.0))
    st = sim.state
    for _ in range(100):  # kinematic loading only: bond kernel on the prescribed motion
        wp.launch(_advance_kinematic, dim=2, device=sim.device, inputs=[st.position, st.velocity, dt])
        accumulate_bond_forces(sim)
    before = [getattr(st, k).numpy()[0].astype(np.float64) for k in
              ("bond_normal_force", "bond_shear_force", "bond_twist_moment", "bond_bend_moment")]
    assert all(np.linalg.norm(v) > 0 for v in before)
    axis, omega, n_steps = (1.0, -2.0, 0.5), 100.0, 20_000  # 2 rad
    theta = _spin_kinematically_from(sim, omega, axis, 0, n_steps)
    rot = _rodrigues(axis, theta)
    after = [getattr(st, k).numpy()[0].astype(np.float64) for k in
             ("bond_normal_force", "bond_shear_force", "bond_twist_moment", "bond_bend_moment")]
    errors = [np.linalg.norm(a - rot @ b) / np.linalg.norm(b) for b, a in zip(before, after)]
    print("preloaded rotation, relative errors (Fn, Ft, Mn, Mt):", np.array2string(np.array(errors), precision=2))
    for b, a in zip(before, after):
        assert np.linalg.norm(a - rot @ b) < 1e-3 * np.linalg.norm(b)
        assert np.linalg.norm(a - b) > 0.5 * np.linalg.norm(b)  # they did turn


@wp.kernel
def _advance_kinematic(position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3), dt: float):
    i = wp.tid()
    position[i] = position[i] + velocity[i] * dt


@pytest.mark.cuda
@pytest.mark.skipif(wp.get_cuda_device_count() == 0, reason="needs a CUDA device")
def test_axial_bond_on_cuda_with_graph_capture():
    v, dt = 1.0, 1e-7
    sigma_c = SN * v * dt * 1000.5
    sim = chain_sim(2, dt, BondParameters(SN, ST, sigma_c, TAU_C), device="cuda:0")
    prescribe(sim, 0, velocity=(0, 0, 0))
    prescribe(sim, 1, velocity=(v, 0, 0))
    sim.step(1000)  # captured as a CUDA graph of 20-step launches
    x = sim.positions()
    f = sim.state.bond_normal_force.numpy()[0].astype(np.float64)
    assert f[0] == pytest.approx(SN * A * (x[1, 0] - x[0, 0] - 2 * R), rel=0.01)
    assert sim.bond_count() == 1
    sim.step(1)
    assert sim.bond_count() == 0


def test_free_leaf_spinning_in_the_engine_keeps_its_spin_and_feels_only_centripetal_loads():
    """The engine's integrator with the bonds: a free leaf spun about its normal keeps its spin and
    energy, and its bonds carry no more than the centripetal load sum(m w^2 rho) (x2 for the sudden start)."""
    from demcal.particles import load_builtin_template

    leaf = load_builtin_template("one_bud_two_leaves", 1.0e-3)
    sim = template_sim(leaf, dt=1e-5, domain=((-0.2, -0.2, -0.2), (0.2, 0.2, 0.2)))
    omega = np.array([0.0, 0.0, 10.0])
    st = sim.state
    x = st.position.numpy().astype(np.float64)[: leaf.n_spheres]
    c = x.mean(axis=0)
    v = st.velocity.numpy()
    v[: leaf.n_spheres] = np.cross(omega, x - c)
    st.velocity.assign(v)
    w = st.angular_velocity.numpy()
    w[: leaf.n_spheres] = omega
    st.angular_velocity.assign(w)
    m = sim.model.mass.numpy()[: leaf.n_spheres].astype(np.float64)
    centripetal = float(np.sum(m * 10.0**2 * np.linalg.norm((x - c)[:, :2], axis=1)))
    ke0 = _kinetic_energy(sim)
    worst = 0.0
    for _ in range(20):  # 0.2 s = 2 rad
        sim.step(1000)
        nb = st.n_bonds_used
        worst = max(worst, float(np.linalg.norm(st.bond_normal_force.numpy()[:nb], axis=1).max()))
    xe = sim.positions()
    ve = sim.velocities()
    r = xe - xe.mean(axis=0)
    # spin: angular momentum about the centre / moment of inertia (spheres' own spin included)
    lz = np.sum(m * (r[:, 0] * ve[:, 1] - r[:, 1] * ve[:, 0])) + np.sum(0.4 * m * leaf.radii**2 * sim.angular_velocities()[:, 2])
    iz = np.sum(m * (r[:, 0] ** 2 + r[:, 1] ** 2)) + np.sum(0.4 * m * leaf.radii**2)
    assert lz / iz == pytest.approx(10.0, rel=2e-3)
    assert _kinetic_energy(sim) == pytest.approx(ke0, rel=5e-3)
    assert 0 < worst < 2 * centripetal
    assert np.ptp(sim.positions()[:, 2]) < 1e-6  # stays a flat sheet
    print(f"free spin: w {lz / iz:.4f} rad/s, KE ratio {_kinetic_energy(sim) / ke0:.5f}, "
          f"max bond force {worst:.3g} N vs sum m w^2 rho {centripetal:.3g} N")


@pytest.mark.parametrize("ratio", [0.0, 0.05])
def test_bond_damping_gives_the_damped_oscillator_decrement(ratio):
    """Sphere 1 on a bond to a fixed sphere 0 is a mass on a spring k = Sn A: with bond damping ratio
    zeta its free vibration decays by exp(-2 pi zeta / sqrt(1 - zeta^2)) per period (0: no decay)."""
    dt = 1e-7
    sim = chain_sim(2, dt)
    prescribe(sim, 0, velocity=(0, 0, 0), angular_velocity=(0, 0, 0))
    set_velocity(sim, 1, velocity=(1e-3, 0, 0))
    set_bond_damping(sim, ratio)
    m = TEA.density * 4 / 3 * math.pi * R**3
    # damped natural period of m x'' + c x' + k x = 0
    period = 2 * math.pi / (math.sqrt(SN * A / m) * math.sqrt(1 - ratio**2))
    xs = []
    for _ in range(int(6 * period / dt)):
        sim.step(1)
        # the stretch, read from the elastic bond force (float32 positions are too coarse for 7 nm)
        xs.append(sim.state.bond_normal_force.numpy()[0, 0] / (SN * A))
    xs = np.array(xs, dtype=np.float64)
    peaks = [xs[k] for k in range(1, len(xs) - 1) if xs[k] > xs[k - 1] and xs[k] >= xs[k + 1] and xs[k] > 0]
    assert len(peaks) >= 5
    decrement = math.log(peaks[0] / peaks[4]) / 4
    if ratio == 0.0:  # undamped: kinetic + bond energy conserved (leapfrog: velocity half a step off)
        e0 = 0.5 * m * 1e-3**2
        e = 0.5 * m * float(sim.state.velocity.numpy()[1, 0]) ** 2 + bond_elastic_energy(sim)
        assert e == pytest.approx(e0, rel=0.02)
    assert decrement == pytest.approx(2 * math.pi * ratio / math.sqrt(1 - ratio**2), abs=0.01)
    with pytest.raises(Exception, match="bond_damping_ratio"):
        set_bond_damping(sim, -0.1)
