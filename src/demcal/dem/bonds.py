"""Parallel bonds: EDEM's Bonding V2 (the Potyondy-Cundall 2004 parallel bond), as a Warp kernel.

A bond joins spheres i and j with a virtual cylinder of radius R_B = min(r_i, r_j) x radius_scale:

    A = pi R_B^2,   J = pi R_B^4 / 2,   I = J / 2.

Forces and moments start at zero when the bond forms and grow incrementally each step
(v, w: velocity and angular velocity of i relative to j at the bond's contact point,
split into components along the bond normal n and in its tangent plane):

    dFn = -vn Sn A dt,   dFt = -vt St A dt,   dMn = -wn St J dt,   dMt = -wt Sn I dt.

Sn, St are the normal and shear stiffness per unit area (N/m^3). Before each increment
the stored vectors are carried along with the bond (normal parts re-aligned with the new n,
tangential parts projected onto the new tangent plane at constant magnitude and turned
about n by the pair's mean spin), so a rigidly moving or rotating body stores no force.

The bond breaks (for good) when

    sigma_max = -Fn/A + |Mt| R_B / I  > critical normal stress,  or
    tau_max   = |Ft|/A + |Mn| R_B / J > critical shear stress,

with Fn the normal force taken positive in compression (Potyondy-Cundall), i.e. -Fn/A is
the tensile stress. The kernel writes the stored forces/moments (the force ON sphere i) and
adds the force/torque to i and the reaction to j.

Optional bond damping (off by default: ``set_bond_damping(sim, ratio)``): viscous terms
-c vn, -c vt, -c wn, -c wt with c = 2 ratio sqrt(m_eff k) for each of the four bond springs
(k = Sn A, St A, St J, Sn I; m_eff the pair's reduced mass or moment of inertia). They are
added each step but not stored, so they neither change the static state nor the breakage
stress. The seed paper's EDEM model has none; use it only to settle quasi-static set-ups.

Optional local damping of bonded spheres (off by default: ``set_local_damping(sim, alpha)``):
Cundall's non-viscous F_d = -alpha |F_unbalanced| sign(v) per component (Potyondy & Cundall
2004 used it for quasi-static loading). Viscous bond damping hardly damps a leaf's slow
swinging mode (its modal ratio is the bond ratio x omega_mode / omega_bond, ~1e-3); local
damping damps every mode alike, so a hanging leaf comes to rest in a few swings.
"""

from __future__ import annotations

import warp as wp

PI = 3.141592653589793


@wp.func
def _rotate_in_plane(u: wp.vec3, n: wp.vec3, c: float, s: float):
    # rotation of a vector u perpendicular to n about n by angle phi (c = cos phi, s = sin phi)
    return u * c + wp.cross(n, u) * s


@wp.func
def _carry_tangential(u: wp.vec3, n: wp.vec3, c: float, s: float):
    # project onto the new tangent plane keeping the magnitude (tilt), then twist about n
    mag = wp.length(u)
    p = u - n * wp.dot(u, n)
    pl = wp.length(p)
    if pl > 0.0:
        p = p * (mag / pl)
    return _rotate_in_plane(p, n, c, s)


@wp.func
def _carry_normal(u: wp.vec3, n: wp.vec3):
    # keep the signed magnitude along the (new) bond normal
    m = wp.length(u)
    if wp.dot(u, n) < 0.0:
        m = -m
    return n * m


@wp.func
def synced64(a32: wp.vec3, a64: wp.vec3d):
    """The float64 copy, unless the float32 value was written from outside (it no longer rounds to it)."""
    r = wp.vec3(a64)
    if r[0] == a32[0] and r[1] == a32[1] and r[2] == a32[2]:
        return a64
    return wp.vec3d(a32)


@wp.kernel
def sync_kinematics64(position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
                      angular_velocity: wp.array(dtype=wp.vec3), position64: wp.array(dtype=wp.vec3d),
                      velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d)):
    # adopt float32 values written from outside (insertion, prescribed motion) into the float64 state
    i = wp.tid()
    position64[i] = synced64(position[i], position64[i])
    velocity64[i] = synced64(velocity[i], velocity64[i])
    angular_velocity64[i] = synced64(angular_velocity[i], angular_velocity64[i])


@wp.kernel
def parallel_bond_forces(
    bond_pairs: wp.array2d(dtype=wp.int32),
    bond_active: wp.array(dtype=wp.int32),
    bond_normal_force: wp.array(dtype=wp.vec3),
    bond_shear_force: wp.array(dtype=wp.vec3),
    bond_twist_moment: wp.array(dtype=wp.vec3),
    bond_bend_moment: wp.array(dtype=wp.vec3),
    bond_normal_stiffness: wp.array(dtype=wp.float32),
    bond_shear_stiffness: wp.array(dtype=wp.float32),
    bond_critical_normal_stress: wp.array(dtype=wp.float32),
    bond_critical_shear_stress: wp.array(dtype=wp.float32),
    bond_radius: wp.array(dtype=wp.float32),
    position: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
    radius: wp.array(dtype=wp.float32),
    active: wp.array(dtype=wp.int32),
    inv_mass: wp.array(dtype=wp.float32),
    inv_inertia: wp.array(dtype=wp.float32),
    dt: float,
    damping_ratio: float,
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    kinematics64: int,
    position64: wp.array(dtype=wp.vec3d),
    velocity64: wp.array(dtype=wp.vec3d),
    angular_velocity64: wp.array(dtype=wp.vec3d),
):
    b = wp.tid()
    if bond_active[b] == 0:
        return
    i = bond_pairs[b, 0]
    j = bond_pairs[b, 1]
    if active[i] == 0 or active[j] == 0:
        # a sphere left the domain: its bonds go with it
        bond_active[b] = 0
        return
    # the bond's kinematics in float64 (the float64 state when the model carries it, synced
    # with the float32 arrays by sync_kinematics64 just before)
    if kinematics64 != 0:
        xi = position64[i]
        xj = position64[j]
        ui = velocity64[i]
        uj = velocity64[j]
        wi64 = angular_velocity64[i]
        wj64 = angular_velocity64[j]
    else:
        xi = wp.vec3d(position[i])
        xj = wp.vec3d(position[j])
        ui = wp.vec3d(velocity[i])
        uj = wp.vec3d(velocity[j])
        wi64 = wp.vec3d(angular_velocity[i])
        wj64 = wp.vec3d(angular_velocity[j])
    d64 = xj - xi
    dist64 = wp.length(d64)
    if dist64 <= wp.float64(0.0):
        return
    n64 = d64 / dist64
    ri = radius[i]
    rj = radius[j]
    # contact point on the line of centres, midway through the gap/overlap
    ci64 = n64 * (wp.float64(ri) + wp.float64(0.5) * (dist64 - wp.float64(ri) - wp.float64(rj)))
    cj64 = ci64 - d64
    v_rel = wp.vec3((ui + wp.cross(wi64, ci64)) - (uj + wp.cross(wj64, cj64)))
    w_rel = wp.vec3(wi64 - wj64)
    n = wp.vec3(n64)
    ci = wp.vec3(ci64)
    cj = wp.vec3(cj64)
    wi = wp.vec3(wi64)
    wj = wp.vec3(wj64)
    vn = n * wp.dot(v_rel, n)
    vt = v_rel - vn
    wn = n * wp.dot(w_rel, n)
    wt = w_rel - wn

    rb = bond_radius[b]
    # Bonding V2 cross-section: A = pi R^2, J = pi R^4 / 2, I = J / 2
    area = PI * rb * rb
    polar = 0.5 * PI * rb * rb * rb * rb
    inertia = 0.5 * polar
    sn = bond_normal_stiffness[b]
    st = bond_shear_stiffness[b]

    # carry the stored force/moments with the bond (objectivity), mean spin about n
    phi = wp.dot(0.5 * (wi + wj), n) * dt
    c = wp.cos(phi)
    s = wp.sin(phi)
    fn = _carry_normal(bond_normal_force[b], n)
    ft = _carry_tangential(bond_shear_force[b], n, c, s)
    mn = _carry_normal(bond_twist_moment[b], n)
    mt = _carry_tangential(bond_bend_moment[b], n, c, s)

    # Potyondy-Cundall increments: dFn = -vn Sn A dt, dFt = -vt St A dt, dMn = -wn St J dt, dMt = -wt Sn I dt
    fn = fn - vn * (sn * area * dt)
    ft = ft - vt * (st * area * dt)
    mn = mn - wn * (st * polar * dt)
    mt = mt - wt * (sn * inertia * dt)

    # breakage: sigma_max = -Fn/A + |Mt| R/I (tension positive), tau_max = |Ft|/A + |Mn| R/J
    tension = wp.dot(fn, n)  # force on i towards j: > 0 when the bond is stretched
    sigma = tension / area + wp.length(mt) * rb / inertia
    tau = wp.length(ft) / area + wp.length(mn) * rb / polar
    if sigma > bond_critical_normal_stress[b] or tau > bond_critical_shear_stress[b]:
        bond_active[b] = 0
        bond_normal_force[b] = wp.vec3(0.0)
        bond_shear_force[b] = wp.vec3(0.0)
        bond_twist_moment[b] = wp.vec3(0.0)
        bond_bend_moment[b] = wp.vec3(0.0)
        return
    bond_normal_force[b] = fn
    bond_shear_force[b] = ft
    bond_twist_moment[b] = mn
    bond_bend_moment[b] = mt

    f = fn + ft
    m = mn + mt
    if damping_ratio > 0.0:
        im = inv_mass[i] + inv_mass[j]
        ii = inv_inertia[i] + inv_inertia[j]
        if im > 0.0:
            # bond damping: c = 2 ratio sqrt(m_eff k) on the normal and shear springs
            f = f - vn * (2.0 * damping_ratio * wp.sqrt(sn * area / im)) - vt * (
                2.0 * damping_ratio * wp.sqrt(st * area / im))
        if ii > 0.0:
            m = m - wn * (2.0 * damping_ratio * wp.sqrt(st * polar / ii)) - wt * (
                2.0 * damping_ratio * wp.sqrt(sn * inertia / ii))
    wp.atomic_add(force, i, f)
    wp.atomic_add(force, j, -f)
    wp.atomic_add(torque, i, m + wp.cross(ci, f))
    wp.atomic_add(torque, j, -m - wp.cross(cj, f))


@wp.func
def _strict_sign(x: float):
    r = 0.0
    if x > 0.0:
        r = 1.0
    elif x < 0.0:
        r = -1.0
    return r


@wp.kernel
def local_damping(
    force: wp.array(dtype=wp.vec3),
    torque: wp.array(dtype=wp.vec3),
    velocity: wp.array(dtype=wp.vec3),
    angular_velocity: wp.array(dtype=wp.vec3),
    mass: wp.array(dtype=wp.float32),
    inv_mass: wp.array(dtype=wp.float32),
    body: wp.array(dtype=wp.int32),
    active: wp.array(dtype=wp.int32),
    gravity: wp.vec3,
    alpha: float,
):
    i = wp.tid()
    if active[i] == 0 or body[i] < 0 or inv_mass[i] == 0.0:
        return
    # Cundall local damping (Potyondy & Cundall 2004): F_d = -alpha |F_unbalanced| sign(v), per component
    f = force[i] + gravity * mass[i]
    v = velocity[i]
    t = torque[i]
    w = angular_velocity[i]
    df = wp.vec3(0.0)
    dq = wp.vec3(0.0)
    for k in range(3):
        df[k] = -alpha * wp.abs(f[k]) * _strict_sign(v[k])
        dq[k] = -alpha * wp.abs(t[k]) * _strict_sign(w[k])
    force[i] = force[i] + df
    torque[i] = torque[i] + dq


def local_damping_coefficient(sim) -> float:
    """The local (Cundall) damping coefficient of bonded spheres in use (0 = off, the default)."""
    return sim.bond_local_damping


def set_local_damping(sim, alpha: float) -> None:
    """Cundall local damping of bonded spheres (0 = off; 0.7 is PFC's quasi-static choice).

    Non-viscous: it removes a fraction of the unbalanced force's work in every mode alike, so a
    slowly swinging leaf comes to rest in a few swings. It is not physical dissipation (the
    seed paper's EDEM model has none): use it for quasi-static set-ups, never for impacts.
    The same as ``sim.bond_local_damping = alpha``.
    """
    sim.bond_local_damping = alpha


def bond_damping_ratio(sim) -> float:
    """The bond damping ratio in use (0 = off, the default)."""
    return sim.bond_damping_ratio


def set_bond_damping(sim, damping_ratio: float) -> None:
    """Turn viscous bond damping on (fraction of critical per bond spring) or off (0);
    the same as ``sim.bond_damping_ratio = damping_ratio``."""
    sim.bond_damping_ratio = damping_ratio


def accumulate_bond_forces(sim) -> None:
    """Add the parallel-bond forces/torques of all intact bonds into ``sim.state.force/torque``.

    Called by ``Simulation`` once per step after the contact forces and before integration.
    """
    st = sim.state
    if st.kinematics64 and st.n_used > 0:
        wp.launch(sync_kinematics64, dim=int(st.n_used), device=sim.device, inputs=[
            st.position, st.velocity, st.angular_velocity, st.position64, st.velocity64, st.angular_velocity64])
    nb = int(st.n_bonds_used)
    if nb == 0:
        return
    wp.launch(parallel_bond_forces, dim=nb, device=sim.device, inputs=[
        st.bond_pairs, st.bond_active, st.bond_normal_force, st.bond_shear_force, st.bond_twist_moment,
        st.bond_bend_moment, st.bond_normal_stiffness, st.bond_shear_stiffness,
        st.bond_critical_normal_stress, st.bond_critical_shear_stress, st.bond_radius,
        st.position, st.velocity, st.angular_velocity, st.radius, st.active, st.inv_mass, st.inv_inertia,
        float(sim.dt), bond_damping_ratio(sim), st.force, st.torque, int(st.kinematics64), st.position64,
        st.velocity64, st.angular_velocity64])
    alpha = local_damping_coefficient(sim)
    if alpha > 0.0:
        wp.launch(local_damping, dim=int(st.n_used), device=sim.device, inputs=[
            st.force, st.torque, st.velocity, st.angular_velocity, st.mass, st.inv_mass, st.body, st.active,
            wp.vec3(*sim.model.gravity), alpha])


def bond_stresses(sim):
    """(sigma_max, tau_max) of every used bond slot, Pa, from the stored forces (numpy, for checks)."""
    import numpy as np

    st = sim.state
    nb = int(st.n_bonds_used)
    rb = st.bond_radius.numpy()[:nb].astype(np.float64)
    area = np.pi * rb**2
    polar = 0.5 * np.pi * rb**4
    inertia = 0.5 * polar
    pairs = st.bond_pairs.numpy()[:nb]
    pos = st.position.numpy().astype(np.float64)
    d = pos[pairs[:, 1]] - pos[pairs[:, 0]]
    n = d / np.linalg.norm(d, axis=1)[:, None]
    fn = st.bond_normal_force.numpy()[:nb].astype(np.float64)
    ft = st.bond_shear_force.numpy()[:nb].astype(np.float64)
    mn = st.bond_twist_moment.numpy()[:nb].astype(np.float64)
    mt = st.bond_bend_moment.numpy()[:nb].astype(np.float64)
    sigma = np.sum(fn * n, axis=1) / area + np.linalg.norm(mt, axis=1) * rb / inertia
    tau = np.linalg.norm(ft, axis=1) / area + np.linalg.norm(mn, axis=1) * rb / polar
    return sigma, tau


def bond_elastic_energy(sim) -> float:
    """Elastic energy stored in the intact bonds, J (for energy bookkeeping; numpy).

    Parallel-bond springs: E = |Fn|^2 / (2 Sn A) + |Ft|^2 / (2 St A) + |Mn|^2 / (2 St J) + |Mt|^2 / (2 Sn I).
    """
    import numpy as np

    st = sim.state
    nb = int(st.n_bonds_used)
    if nb == 0:
        return 0.0
    act = st.bond_active.numpy()[:nb] != 0
    rb = st.bond_radius.numpy()[:nb][act].astype(np.float64)
    sn = st.bond_normal_stiffness.numpy()[:nb][act].astype(np.float64)
    stf = st.bond_shear_stiffness.numpy()[:nb][act].astype(np.float64)
    area, polar = np.pi * rb**2, 0.5 * np.pi * rb**4
    sq = lambda arr: np.sum(arr.numpy()[:nb][act].astype(np.float64) ** 2, axis=1)  # noqa: E731
    return float(np.sum(sq(st.bond_normal_force) / (2 * sn * area) + sq(st.bond_shear_force) / (2 * stf * area)
                        + sq(st.bond_twist_moment) / (2 * stf * polar)
                        + sq(st.bond_bend_moment) / (2 * sn * 0.5 * polar)))
