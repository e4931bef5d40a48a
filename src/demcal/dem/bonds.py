"""Parallel bonds: EDEM's Bonding V2 (the Potyondy-Cundall 2004 parallel bond), as a Warp kernel.

A bond joins spheres i and j with a virtual cylinder of radius R_B = min(r_i, r_j) x radius_scale:

    A = pi R_B^2,   J = pi R_B^4 / 2,   I = J / 2.

Forces and moments start at zero when the bond forms and grow incrementally each step
(v, w: velocity and angular velocity of i relative to j at the bond's contact point,
split into components along the bond normal n and in its tangent plane):

    dFn = -vn Sn A dt,   dFt = -vt St A dt,   dMn = -wn St J dt,   dMt = -wt Sn I dt.

Sn, St are the normal and shear stiffness per unit area (N/m^3). Before each increment
the stored quantities are carried along with the bond, so a rigidly moving or rotating body
stores no force: the normal force and twist moment are signed magnitudes along the bond's
normal (``bond_normal_force_s``, ``bond_twist_moment_s``) and turn with it as they are; the shear
force and bending moment are turned by the smallest rotation taking the bond's last normal
(``bond_normal``, per bond) onto the new one, then about the new normal by the pair's mean spin.

The bond breaks (for good) when

    sigma_max = -Fn/A + |Mt| R_B / I  > critical normal stress,  or
    tau_max   = |Ft|/A + |Mn| R_B / J > critical shear stress,

with Fn the normal force taken positive in compression (Potyondy-Cundall), i.e. -Fn/A is
the tensile stress. The kernel writes the stored forces/moments (the force ON sphere i) and
either adds the force/torque to i and the reaction to j (scatter, the CPU default) or writes the
bond's force on i and its torques on i and j, which the integrator sums per sphere over the
sphere's bond list (gather: no float atomics, bitwise repeatable on a GPU).

Optional bond damping (off by default: ``Simulation(bond_damping_ratio=ratio)``): viscous terms
-c vn, -c vt, -c wn, -c wt with c = 2 ratio sqrt(m_eff k) for each of the four bond springs
(k = Sn A, St A, St J, Sn I; m_eff the pair's reduced mass or moment of inertia). They are
added each step but not stored, so they neither change the static state nor the breakage
stress. The seed paper's EDEM model has none; use it only to settle quasi-static set-ups.

Optional local damping of bonded spheres (off by default: ``Simulation(bond_local_damping=alpha)``):
Cundall's non-viscous F_d = -alpha |F_unbalanced| sign(v) per component (Potyondy & Cundall
2004 used it for quasi-static loading). Viscous bond damping hardly damps a leaf's slow
swinging mode (its modal ratio is the bond ratio x omega_mode / omega_bond, ~1e-3); local
damping damps every mode alike, so a hanging leaf comes to rest in a few swings.
"""

from __future__ import annotations

import functools

import numpy as np
import warp as wp

from demcal.dem import bond_lanes
from demcal.dem.bond_lanes import cpu_contracted_options as _cpu_contracted_options
from demcal.dem.contact import cundall_local_damping, synced64

PI = wp.constant(3.141592653589793)


@wp.func
def _carry_tangential(u: wp.vec3, n: wp.vec3, c: wp.float32, s: wp.float32):
    # project onto the new tangent plane keeping the magnitude (tilt), then twist about n by phi
    # (c = cos phi, s = sin phi): k (c p + s n x u) with p = u - (u.n) n, k = |u| / |p|, |p|^2 = |u|^2 - (u.n)^2
    # (the fallback of _turn_tangential for a bond whose normal turned by more than 120 degrees in a step)
    un = wp.dot(u, n)
    ul2 = wp.length_sq(u)
    pl2 = ul2 - un * un
    k = wp.float32(1.0)
    if pl2 > wp.float32(0.0):
        k = wp.sqrt(ul2 / pl2)
    return (u - n * un) * (c * k) + wp.cross(n, u) * (s * k)


@wp.func
def _turn_tangential(u: wp.vec3, n: wp.vec3, ab: wp.vec3, v: wp.vec3, h: wp.float32, c: wp.float32,
                     s: wp.float32):
    # u (in the tangent plane of the old normal a) turned with the bond: the smallest rotation taking a to
    # the new normal n, R u = u - q (a + n) with q = (u.n) / (1 + a.n) (exact for u perpendicular to a, and
    # always exactly in the new tangent plane), then the twist about n by phi (c = cos phi, s = sin phi):
    # c R u + s n x R u, with n x R u = n x u + q (a x n); ab = a + n, v = a x n, h = 1 / (1 + a.n)
    q = wp.dot(u, n) * h
    return (u - ab * q) * c + (wp.cross(n, u) + v * q) * s


@wp.func
def cos_sin(phi: wp.float32):
    # (cos phi, sin phi); Taylor series below 0.01 rad (the usual turn per step: exact to float32)
    p2 = phi * phi
    if p2 < wp.float32(1.0e-4):
        return (wp.float32(1.0) - p2 * (wp.float32(0.5) - p2 * wp.float32(1.0 / 24.0)),
                phi * (wp.float32(1.0) - p2 * (wp.float32(1.0 / 6.0) - p2 * wp.float32(1.0 / 120.0))))
    return wp.cos(phi), wp.sin(phi)


@wp.func
def exceeds(scale: wp.float32, u: wp.vec3, limit: wp.float32) -> bool:
    # scale |u| > limit, without the square root (scale > 0)
    if limit < wp.float32(0.0):
        return True
    return scale * scale * wp.length_sq(u) > limit * limit


@wp.func
def breaks(mt: wp.vec3, ft: wp.vec3, normal_room: wp.float32, shear_room: wp.float32, rb: wp.float32) -> bool:
    # exceeds(4, mt, normal_room) or exceeds(rb, ft, shear_room), as one test without short circuits
    # (both sides are cheap and a bond almost never breaks: one well-predicted branch instead of four)
    tensile = (normal_room < wp.float32(0.0)) or (
        wp.float32(4.0) * wp.float32(4.0) * wp.length_sq(mt) > normal_room * normal_room)
    shear = (shear_room < wp.float32(0.0)) or (rb * rb * wp.length_sq(ft) > shear_room * shear_room)
    return tensile or shear


@functools.lru_cache(maxsize=None)
def bond_kernel(kinematics64: bool, damping: bool, gather: bool):
    """The parallel-bond kernel specialised for one configuration (compiled once per configuration):
    kinematics64: relative motion from the float64 state (bonded models carry it), else from the
    float32 arrays widened; damping: viscous bond damping on; gather: write the bond's force and
    torques (``bond_force``, ``bond_torque_i``, ``bond_torque_j``) for the integrator to sum, else add
    them into ``force``/``torque``.

    On the CPU a scatter, undamped, float64-state configuration runs ``demcal.dem.bond_lanes`` instead
    (the same arithmetic eight bonds at a time in SIMD lanes); ``bond_launch`` picks the kernel."""
    K64 = bool(kinematics64)
    DAMP = bool(damping)
    GATHER = bool(gather)

    @wp.kernel(enable_backward=False, module="unique", module_options=_cpu_contracted_options())
    def parallel_bond_forces(
        bond_pairs: wp.array(dtype=wp.vec2i), bond_active: wp.array(dtype=wp.int32),
        bond_normal: wp.array(dtype=wp.vec3), bond_normal_force_s: wp.array(dtype=wp.float32),
        bond_shear_force: wp.array(dtype=wp.vec3), bond_twist_moment_s: wp.array(dtype=wp.float32),
        bond_bend_moment: wp.array(dtype=wp.vec3),
        bond_normal_stiffness: wp.array(dtype=wp.float32), bond_shear_stiffness: wp.array(dtype=wp.float32),
        bond_critical_normal_stress: wp.array(dtype=wp.float32),
        bond_critical_shear_stress: wp.array(dtype=wp.float32), bond_radius: wp.array(dtype=wp.float32),
        position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
        angular_velocity: wp.array(dtype=wp.vec3), radius: wp.array(dtype=wp.float32),
        active: wp.array(dtype=wp.int32), inv_mass: wp.array(dtype=wp.float32),
        inv_inertia: wp.array(dtype=wp.float32), position64: wp.array(dtype=wp.vec3d),
        velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d),
        dt: wp.float32, damping_ratio: wp.float32,
        force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3),
        bond_force: wp.array(dtype=wp.vec3), bond_torque_i: wp.array(dtype=wp.vec3),
        bond_torque_j: wp.array(dtype=wp.vec3),
    ):
        b = wp.tid()
        if wp.static(GATHER):
            # a broken or unused bond adds nothing
            bond_force[b] = wp.vec3(0.0)
            bond_torque_i[b] = wp.vec3(0.0)
            bond_torque_j[b] = wp.vec3(0.0)
        if bond_active[b] == 0:
            return
        pair = bond_pairs[b]
        # sphere indices are >= 0: the mask tells the compiler so, which drops the negative-index
        # wrap (i += shape when i < 0) of each of the ~16 array accesses below (measured ~5 % of the kernel)
        i = pair[0] & 0x7FFFFFFF
        j = pair[1] & 0x7FFFFFFF
        if active[i] == 0 or active[j] == 0:
            # a sphere left the domain: its bonds go with it
            bond_active[b] = 0
            return
        # the bond's kinematics in float64 (the float64 state when the model carries it, synced with
        # the float32 arrays by the contact kernel just before)
        xi = wp.vec3d()
        xj = wp.vec3d()
        ui = wp.vec3d()
        uj = wp.vec3d()
        wi64 = wp.vec3d()
        wj64 = wp.vec3d()
        if wp.static(K64):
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
        # geometry in float32 (n, the contact points), the relative velocity
        # v_rel = (u_i + w_i x c_i) - (u_j + w_j x c_j) with c_j = c_i - d: (u_i - u_j) + w_j x d + w_rel x c_i,
        # its rigid part in float64 (a rigid motion gives u_i - u_j = -w x d: zero to float64 rounding)
        d64 = xj - xi
        d = wp.vec3(d64)
        dist = wp.length(d)
        if dist <= wp.float32(0.0):
            return
        n = d * (wp.float32(1.0) / dist)
        ri = radius[i]
        rj = radius[j]
        # contact point on the line of centres, midway through the gap/overlap
        ci = n * (ri + wp.float32(0.5) * (dist - ri - rj))
        w_rel64 = wi64 - wj64
        w_rel = wp.vec3(w_rel64)
        v_rel = wp.vec3((ui - uj) + wp.cross(wj64, d64)) + wp.cross(w_rel, ci)
        vn_s = wp.dot(v_rel, n)
        vt = v_rel - n * vn_s
        wn_s = wp.dot(w_rel, n)
        wt = w_rel - n * wn_s

        rb = bond_radius[b]
        # Bonding V2 cross-section: A = pi R^2, J = pi R^4 / 2, I = J / 2
        rb2 = rb * rb
        area = PI * rb2
        polar = wp.float32(0.5) * area * rb2
        inertia = wp.float32(0.5) * polar
        sn = bond_normal_stiffness[b]
        st = bond_shear_stiffness[b]

        # carry the stored force/moments with the bond (objectivity): the normal parts are signed magnitudes
        # along the normal (they turn with it as they are); the tangential vectors turn by the smallest
        # rotation from the bond's last normal a to n, then by the pair's mean spin about n
        phi = wp.float32(0.5) * wp.dot(wp.vec3(wi64 + wj64), n) * dt
        c, s = cos_sin(phi)
        fn_s = bond_normal_force_s[b]
        mn_s = bond_twist_moment_s[b]
        a = bond_normal[b]
        cos_an = wp.dot(a, n)
        ft = bond_shear_force[b]
        mt = bond_bend_moment[b]
        if cos_an > wp.float32(-0.5):
            h = wp.float32(1.0) / (wp.float32(1.0) + cos_an)
            ab = a + n
            v = wp.cross(a, n)
            ft = _turn_tangential(ft, n, ab, v, h, c, s)
            mt = _turn_tangential(mt, n, ab, v, h, c, s)
        else:
            # the normal turned by more than 120 degrees in one step (never in a sane run): project instead
            ft = _carry_tangential(ft, n, c, s)
            mt = _carry_tangential(mt, n, c, s)

        # Potyondy-Cundall increments: dFn = -vn Sn A dt, dFt = -vt St A dt, dMn = -wn St J dt, dMt = -wt Sn I dt
        sn_a_dt = sn * (area * dt)
        st_a_dt = st * (area * dt)
        fn_s = fn_s - vn_s * sn_a_dt
        ft = ft - vt * st_a_dt
        mn_s = mn_s - wn_s * (st_a_dt * (wp.float32(0.5) * rb2))  # St J dt, J = A R^2 / 2
        mt = mt - wt * (sn_a_dt * (wp.float32(0.25) * rb2))  # Sn I dt, I = A R^2 / 4

        # breakage: sigma_max = -Fn/A + |Mt| R/I > sigma_c or tau_max = |Ft|/A + |Mn| R/J > tau_c, both
        # sides times A R (> 0; R A/I = 4/R, R A/J = 2/R); fn_s > 0 when the bond is stretched
        area_r = area * rb
        if breaks(mt, ft, bond_critical_normal_stress[b] * area_r - fn_s * rb,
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
        if wp.static(DAMP):
            im = inv_mass[i] + inv_mass[j]
            ii = inv_inertia[i] + inv_inertia[j]
            if im > wp.float32(0.0):
                # bond damping: c = 2 ratio sqrt(m_eff k) on the normal and shear springs
                f = f - n * (vn_s * wp.float32(2.0) * damping_ratio * wp.sqrt(sn * area / im)) - vt * (
                    wp.float32(2.0) * damping_ratio * wp.sqrt(st * area / im))
            if ii > wp.float32(0.0):
                m = m - n * (wn_s * wp.float32(2.0) * damping_ratio * wp.sqrt(st * polar / ii)) - wt * (
                    wp.float32(2.0) * damping_ratio * wp.sqrt(sn * inertia / ii))
        t_i = m + wp.cross(ci, f)
        t_j = wp.cross(d, f) - t_i  # -m - c_j x f with c_j = c_i - d
        if wp.static(GATHER):
            bond_force[b] = f
            bond_torque_i[b] = t_i
            bond_torque_j[b] = t_j
        else:
            wp.atomic_add(force, i, f)
            wp.atomic_sub(force, j, f)
            wp.atomic_add(torque, i, t_i)
            wp.atomic_add(torque, j, t_j)

    return parallel_bond_forces


@wp.kernel(enable_backward=False)
def sync_kinematics64(position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
                      angular_velocity: wp.array(dtype=wp.vec3), position64: wp.array(dtype=wp.vec3d),
                      velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d)):
    # adopt float32 values written from outside (insertion, prescribed motion) into the float64 state
    i = wp.tid()
    position64[i] = synced64(position[i], position64[i])
    velocity64[i] = synced64(velocity[i], velocity64[i])
    angular_velocity64[i] = synced64(angular_velocity[i], angular_velocity64[i])


@wp.kernel(enable_backward=False)
def local_damping(force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3),
                  velocity: wp.array(dtype=wp.vec3), angular_velocity: wp.array(dtype=wp.vec3),
                  mass: wp.array(dtype=wp.float32), inv_mass: wp.array(dtype=wp.float32),
                  body: wp.array(dtype=wp.int32), active: wp.array(dtype=wp.int32), gravity: wp.vec3,
                  alpha: wp.float32):
    # the integrator's local damping as a pass of its own (for accumulate_bond_forces)
    i = wp.tid()
    if active[i] == 0 or body[i] < 0 or inv_mass[i] == wp.float32(0.0):
        return
    force[i] = force[i] + cundall_local_damping(force[i] + gravity * mass[i], velocity[i], alpha)
    torque[i] = torque[i] + cundall_local_damping(torque[i], angular_velocity[i], alpha)


def bond_kernel_inputs(sim, gather_outputs=None) -> list:
    """The bond kernel's inputs for a simulation (the per-bond outputs: ``gather_outputs`` or dummies)."""
    st, model = sim.state, sim.model
    outs = gather_outputs or (st.bond_shear_force,) * 3
    return [model.bond_pairs, st.bond_active, st.bond_normal, st.bond_normal_force_s, st.bond_shear_force,
            st.bond_twist_moment_s, st.bond_bend_moment, model.bond_normal_stiffness, model.bond_shear_stiffness,
            model.bond_critical_normal_stress, model.bond_critical_shear_stress, model.bond_radius,
            st.position, st.velocity, st.angular_velocity, model.radius, st.active, model.inv_mass, model.inv_inertia,
            st.position64, st.velocity64, st.angular_velocity64, float(sim.dt), sim.bond_damping_ratio,
            st.force, st.torque, *outs]


def bond_launch(sim, gather: bool = False, gather_outputs=None) -> tuple:
    """(kernel, dim, inputs) of the bond step for a simulation: the eight-lane CPU kernel
    (``demcal.dem.bond_lanes``) where it serves, else ``bond_kernel``."""
    st = sim.state
    if bond_lanes.usable(sim, gather):
        return bond_lanes.bond_lanes_kernel(), bond_lanes.dim(st.n_bonds_used), bond_lanes.lanes_inputs(sim)
    kernel = bond_kernel(bool(st.kinematics64), sim.bond_damping_ratio > 0.0, gather)
    return kernel, int(st.n_bonds_used), bond_kernel_inputs(sim, gather_outputs)


def bond_lists(pairs: np.ndarray, n_spheres: int) -> tuple[np.ndarray, np.ndarray]:
    """Each sphere's bonds (CSR: start (n+1,), entries 2 b + side, side 0 for the bond's i, 1 for its j),
    in bond order: the order the integrator sums a sphere's bond forces in (gather)."""
    b = np.arange(len(pairs), dtype=np.int64)
    owner = np.concatenate([pairs[:, 0], pairs[:, 1]]).astype(np.int64)
    code = np.concatenate([2 * b, 2 * b + 1])
    order = np.lexsort((code, owner))
    start = np.zeros(n_spheres + 1, dtype=np.int32)
    start[1:] = np.cumsum(np.bincount(owner, minlength=n_spheres)[:n_spheres])
    return start, code[order].astype(np.int32)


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
    """Add the parallel-bond forces/torques of all intact bonds into ``sim.state.force/torque``
    (and the local damping of bonded spheres, when on), as one pass of its own.

    ``Simulation`` runs the same kernel inside its step (fused with the contact kernel's float64
    sync and the integrator); this stand-alone pass serves tests that drive the bond kernel on
    prescribed motion.
    """
    st, model = sim.state, sim.model
    if st.kinematics64 and st.n_used > 0:
        wp.launch(sync_kinematics64, dim=int(st.n_used), device=sim.device, inputs=[
            st.position, st.velocity, st.angular_velocity, st.position64, st.velocity64, st.angular_velocity64])
    nb = int(st.n_bonds_used)
    if nb == 0:
        return
    kernel, dim, inputs = bond_launch(sim)
    wp.launch(kernel, dim=dim, device=sim.device, inputs=inputs)
    if sim.bond_local_damping > 0.0:
        wp.launch(local_damping, dim=int(st.n_used), device=sim.device, inputs=[
            st.force, st.torque, st.velocity, st.angular_velocity, model.mass, model.inv_mass, model.body, st.active,
            wp.vec3(*sim.model.gravity), sim.bond_local_damping])


def bond_stresses(sim):
    """(sigma_max, tau_max) of every used bond slot, Pa, from the stored forces (numpy, for checks)."""
    st, model = sim.state, sim.model
    nb = int(st.n_bonds_used)
    rb = model.bond_radius.numpy()[:nb].astype(np.float64)
    area = np.pi * rb**2
    polar = 0.5 * np.pi * rb**4
    inertia = 0.5 * polar
    fn = st.bond_normal_force_s.numpy()[:nb].astype(np.float64)
    ft = st.bond_shear_force.numpy()[:nb].astype(np.float64)
    mn = st.bond_twist_moment_s.numpy()[:nb].astype(np.float64)
    mt = st.bond_bend_moment.numpy()[:nb].astype(np.float64)
    sigma = fn / area + np.linalg.norm(mt, axis=1) * rb / inertia
    tau = np.linalg.norm(ft, axis=1) / area + np.abs(mn) * rb / polar
    return sigma, tau


def bond_elastic_energy(sim) -> float:
    """Elastic energy stored in the intact bonds, J (for energy bookkeeping; numpy).

    Parallel-bond springs: E = |Fn|^2 / (2 Sn A) + |Ft|^2 / (2 St A) + |Mn|^2 / (2 St J) + |Mt|^2 / (2 Sn I).
    """
    st, model = sim.state, sim.model
    nb = int(st.n_bonds_used)
    if nb == 0:
        return 0.0
    act = st.bond_active.numpy()[:nb] != 0
    rb = model.bond_radius.numpy()[:nb][act].astype(np.float64)
    sn = model.bond_normal_stiffness.numpy()[:nb][act].astype(np.float64)
    stf = model.bond_shear_stiffness.numpy()[:nb][act].astype(np.float64)
    area, polar = np.pi * rb**2, 0.5 * np.pi * rb**4
    sq = lambda arr: np.sum(arr.numpy()[:nb][act].astype(np.float64).reshape(int(act.sum()), -1) ** 2,  # noqa: E731
                            axis=1)
    return float(np.sum(sq(st.bond_normal_force_s) / (2 * sn * area) + sq(st.bond_shear_force) / (2 * stf * area)
                        + sq(st.bond_twist_moment_s) / (2 * stf * polar)
                        + sq(st.bond_bend_moment) / (2 * sn * 0.5 * polar)))
