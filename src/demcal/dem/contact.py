"""Hertz-Mindlin (no slip) contact with EDEM's damping, Coulomb friction and rolling friction.

One kernel computes every sphere-sphere and sphere-wall contact of a step (one launch; on
Warp's CPU backend a kernel is one serial loop, so the work per contact is kept tight and in
float32 throughout). Pairs come from the Verlet lists of ``neighbours.py`` in one of two forms:

* scatter (the CPU default): a half list, each pair once, owned by the lower index; the partner
  receives the reaction by ``atomic_add`` (on the CPU a plain add: the loop is serial).
* gather (the CUDA default): a full list, each pair in both spheres' lists; each thread sums its
  own sphere's force and torque, no float atomics, so a run is bitwise repeatable on a GPU. Both
  threads compute the pair in the same canonical order (lower index first), so they get bitwise
  the same force (Newton's third law holds exactly) and store the same history.

Tangential (and type C rolling) history is stored per list slot. The kernels are specialised at
compile time (``contact_kernel(...)``, ``integrate_kernel(...)``: rolling model, energy
tracking, gather or scatter, float64 kinematics, wall-force totals, launch order), so a GPU
thread carries only the registers its model needs.

Definitions (EDEM Hertz-Mindlin (no slip); R* = ri rj/(ri+rj), m* = mi mj/(mi+mj),
1/E* = sum (1-nu^2)/E, 1/G* = sum (2-nu)/G, beta = ln e / sqrt(ln^2 e + pi^2)):

* normal:      Fn = 4/3 E* sqrt(R*) d^1.5,  Sn = 2 E* sqrt(R* d)
* damping:     Fn_d = -2 sqrt(5/6) beta sqrt(Sn m*) vn   (opposes the normal relative velocity)
* tangential:  Ft = -St s,  St = 8 G* sqrt(R* d), s accumulated tangential displacement,
               Ft_d = -2 sqrt(5/6) beta sqrt(St m*) vt, |Ft| <= mu_s max(Fn, 0)
* rolling A:   tau = -mu_r |Fn| a_i w_hat_i (EDEM standard; applied in the integrator so it can
               only bring the spin to rest, never reverse it); a_i = centre-to-contact distance
* rolling C:   elastic-plastic spring-dashpot (Ai et al. 2011): k_r = 2.25 Sn mu_r^2 R*^2,
               |M_k| <= mu_r R* |Fn|, damping eta_r 2 sqrt(I_r k_r) while not fully mobilised.
* rolling cdt: LIGGGHTS-PUBLIC 3.8 ``rolling_friction cdt`` (src/rolling_model_cdt.h): on i,
               tau = -mu_r Fn_el r_roll P_t(w_rel / |w_rel|), Fn_el = kn d the elastic Hertz
               force, w_rel = w_i - w_j (a wall: w_i), P_t removes the part along the normal,
               r_roll = R* between spheres and R_i - d/2 against a wall; j gets +tau. Capped so
               that the contact alone cannot reverse the relative spin within a step (LIGGGHTS
               has no cap: its torque chatters around zero relative spin).
"""

from __future__ import annotations

import functools

import warp as wp

from demcal.dem.state import PAIR_PARAMETERS
from demcal.dem.walls import face_closest_feature

# forward kernels only: no adjoint code to compile
wp.set_module_options({"enable_backward": False})

# rolling-resistance models (compile-time constants of the kernels)
ROLLING_NONE = wp.constant(0)
ROLLING_TYPE_A = wp.constant(1)
ROLLING_TYPE_C = wp.constant(2)
ROLLING_CDT = wp.constant(3)
ROLLING_MODELS = {"none": ROLLING_NONE, "A": ROLLING_TYPE_A, "C": ROLLING_TYPE_C, "cdt": ROLLING_CDT}


@wp.func
def rotate_into_plane(s: wp.vec3, n: wp.vec3) -> wp.vec3:
    # history rotated into the current contact plane, magnitude kept
    mag2 = wp.length_sq(s)
    if mag2 == wp.float32(0.0):
        return s
    st = s - wp.dot(s, n) * n
    m2 = wp.length_sq(st)
    if m2 > wp.float32(0.0):
        return st * wp.sqrt(mag2 / m2)
    return wp.vec3(0.0)


@wp.func
def hertz_mindlin(n: wp.vec3, delta: wp.float32, v_rel: wp.vec3, r_eff: wp.float32, m_eff: wp.float32,
                  e_eff: wp.float32, g_eff: wp.float32, damp: wp.float32, damp_t: wp.float32, mu_s: wp.float32,
                  s_in: wp.vec3, dt: wp.float32, track: int):
    """Returns (normal force on i along n, tangential force on i, new shear history, |Fn|,
    stored energy, dissipated normal, dissipated tangential); n points from the partner to i."""
    sqrt_rd = wp.sqrt(r_eff * delta)
    # EDEM Hertz-Mindlin normal stiffness Sn = 2 E* sqrt(R* d); Fn = 4/3 E* sqrt(R*) d^1.5 = 2/3 Sn d
    sn = wp.float32(2.0) * e_eff * sqrt_rd
    fn_el = wp.float32(0.6666667) * sn * delta
    vn = wp.dot(v_rel, n)
    # EDEM normal damping -2 sqrt(5/6) beta sqrt(Sn m*) vn
    root_sn_m = wp.sqrt(sn * m_eff)
    cn = damp * root_sn_m
    fn = fn_el - cn * vn
    # EDEM tangential stiffness St = 8 G* sqrt(R* d)
    st = wp.float32(8.0) * g_eff * sqrt_rd
    vt = v_rel - vn * n
    s_rot = rotate_into_plane(s_in, n)
    s = s_rot + vt * dt
    # EDEM tangential damping -2 sqrt(5/6) beta sqrt(St m*) vt, sqrt(St m*) = sqrt(4 G*/E*) sqrt(Sn m*)
    ct = damp_t * root_sn_m
    ft = -st * s - ct * vt
    fn_abs = wp.abs(fn)
    ft_mag2 = wp.length_sq(ft)
    # Coulomb limit mu_s max(Fn, 0): no friction while the dashpot pulls (tensile tail of a contact)
    ft_max = mu_s * wp.max(fn, wp.float32(0.0))
    sliding = int(0)
    if ft_mag2 > ft_max * ft_max:
        sliding = 1
        # Coulomb limit: scale the force, keep the spring consistent with it
        ft = ft * (ft_max / wp.sqrt(ft_mag2))
        if st > wp.float32(0.0):
            # the spring alone carries the Coulomb force while sliding (as LIGGGHTS): folding the
            # dashpot into it, s = -(ft + ct vt)/st, flips the spring whenever ct|vt| > mu Fn and cost
            # up to 10 % of the sliding impulse (Chung & Ooi test 6, tests/dem/test_chung_ooi_oblique.py)
            s = -ft / st
    e_stored = wp.float32(0.0)
    diss_n = wp.float32(0.0)
    diss_t = wp.float32(0.0)
    if track != 0:
        # Hertz elastic energy 2/5 Fn d (the energy parked in the tangential spring is booked with
        # the tangential work and returns through it; the spring stiffness changes with the
        # overlap, so it is not a potential energy)
        e_stored = wp.float32(0.4) * fn_el * delta
        diss_n = cn * vn * vn * dt
        if sliding == 0:
            # tangential work taken from the bodies this step (trapezoid rule for the spring: its
            # force at the start of the step is -St s_rot): dashpot + spring while sticking
            diss_t = ct * wp.length_sq(vt) * dt + wp.float32(0.5) * st * wp.dot(s_rot + s, vt) * dt
        else:
            # sliding: mean of the start-of-step spring force and the Coulomb force, times the slip
            diss_t = -wp.float32(0.5) * wp.dot(ft - st * s_rot, vt) * dt
    return fn, ft, s, fn_abs, e_stored, diss_n, diss_t


@wp.func
def rolling_type_c(n: wp.vec3, w_rel: wp.vec3, m_in: wp.vec3, sn: wp.float32, r_eff: wp.float32,
                   fn_abs: wp.float32, mu_r: wp.float32, inertia_eff: wp.float32, eta: wp.float32,
                   dt: wp.float32):
    """Ai et al. (2011) type C rolling resistance: returns (torque on i, new spring torque, dissipated)."""
    wr = w_rel - wp.dot(w_rel, n) * n
    # rolling stiffness k_r = 2.25 k_n mu_r^2 R*^2 (Ai et al. 2011, Eq. 11, Hertz tangent stiffness)
    kr = wp.float32(2.25) * sn * mu_r * mu_r * r_eff * r_eff
    m_rot = rotate_into_plane(m_in, n)
    mk = m_rot - kr * wr * dt
    m_max = mu_r * r_eff * fn_abs
    mk_mag = wp.length(mk)
    md = wp.vec3(0.0)
    if mk_mag > m_max:
        if mk_mag > wp.float32(0.0):
            mk = mk * (m_max / mk_mag)
    else:
        # viscous damping C_r = eta 2 sqrt(I_r k_r), only while the spring is not fully mobilised
        md = -eta * wp.float32(2.0) * wp.sqrt(inertia_eff * kr) * wr
    tau = mk + md
    diss = wp.float32(0.0)
    if kr > wp.float32(0.0):
        diss = -wp.dot(tau, wr) * dt - (wp.length_sq(mk) - wp.length_sq(m_rot)) / (wp.float32(2.0) * kr)
    return tau, mk, diss


@wp.func
def rolling_cdt(n: wp.vec3, w_rel: wp.vec3, fn_el: wp.float32, r_roll: wp.float32, mu_r: wp.float32,
                inv_inertia_sum: wp.float32, dt: wp.float32, cap: int) -> wp.vec3:
    """LIGGGHTS ``rolling_friction cdt`` torque on i (the partner gets the opposite); cap != 0 limits it
    so the relative spin is not reversed within the step (LIGGGHTS itself has no such cap)."""
    wmag = wp.length(w_rel)
    if wmag <= wp.float32(0.0) or fn_el <= wp.float32(0.0):
        return wp.vec3(0.0)
    # LIGGGHTS rolling_model_cdt.h: tau_i = -mu_r (kn d) r_roll w_rel/|w_rel|, torsional part removed
    u = w_rel * (wp.float32(1.0) / wmag)
    ut = u - wp.dot(u, n) * n
    m = mu_r * fn_el * r_roll
    # cap: dt m |ut| (1/I_i + 1/I_j) <= |w_rel_t| = wmag |ut|, so this contact alone brings the
    # tangential relative spin at most to rest within the step, never reverses it
    if cap != 0 and inv_inertia_sum > wp.float32(0.0):
        m = wp.min(m, wmag / (dt * inv_inertia_sum))
    return -m * ut


@wp.func
def inverse_inertia_about_contact(inv_inertia: wp.float32, mass: wp.float32, arm: wp.float32) -> wp.float32:
    # 1 / (I + m a^2) (parallel axes), written with the inverse so a kinematic sphere (1/I = 0) gives 0
    return inv_inertia / (wp.float32(1.0) + inv_inertia * mass * arm * arm)


@wp.func
def effective_inertia(inv_a: wp.float32, inv_b: wp.float32) -> wp.float32:
    # I_a I_b / (I_a + I_b) = 1 / (1/I_a + 1/I_b); 0 when both are kinematic (nothing to damp)
    inv_sum = inv_a + inv_b
    if inv_sum > wp.float32(0.0):
        return wp.float32(1.0) / inv_sum
    return wp.float32(0.0)


@wp.func
def closest_on_face(p: wp.vec3, t: int, verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32),
                    bary: wp.array(dtype=wp.vec3)):
    return face_closest_feature(p, t, verts, faces, bary)


@wp.func
def neighbour_face_wins(p: wp.vec3, r: wp.float32, t: int, dist: wp.float32, eps: wp.float32,
                        first: int, last: int, feature_faces: wp.array(dtype=wp.int32),
                        verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32),
                        bary: wp.array(dtype=wp.vec3)) -> int:
    """1 if a triangle feature_faces[first:last] (other than t) touching the sphere has a closer
    contact, or an equally close face contact, or an equally close one with a lower index."""
    for k in range(first, last):
        a = feature_faces[k]
        if a != t:
            q = closest_on_face(p, a, verts, faces, bary)
            da = wp.length(p - wp.vec3(q[0], q[1], q[2]))
            if da < r:
                if da < dist - eps:
                    return 1
                if da <= dist + eps and (q[3] == wp.float32(0.0) or a < t):
                    return 1
    return 0


@wp.func
def shared_feature_kept(p: wp.vec3, r: wp.float32, t: int, feat: int, dist: wp.float32,
                        verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32), bary: wp.array(dtype=wp.vec3),
                        face_edges: wp.array(dtype=wp.int32), edge_start: wp.array(dtype=wp.int32),
                        edge_faces: wp.array(dtype=wp.int32), vert_start: wp.array(dtype=wp.int32),
                        vert_faces: wp.array(dtype=wp.int32)) -> int:
    """An edge/vertex contact counts only if no triangle sharing the feature has a closer contact,
    or an equally close face contact, or an equally close one with a lower index."""
    # "equally close": within float32 rounding of the coordinates (two triangles computing the
    # same shared point) plus a millionth of the radius
    eps = wp.float32(1.0e-6) * r + wp.float32(3.0e-7) * wp.length(p)
    if feat >= 4:
        e = face_edges[3 * t + feat - 4]
        return 1 - neighbour_face_wins(p, r, t, dist, eps, edge_start[e], edge_start[e + 1], edge_faces,
                                       verts, faces, bary)
    v = faces[3 * t + feat - 1]
    return 1 - neighbour_face_wins(p, r, t, dist, eps, vert_start[v], vert_start[v + 1], vert_faces,
                                   verts, faces, bary)


@wp.func
def face_contact_kept(p: wp.vec3, r: wp.float32, t: int, dist: wp.float32, verts: wp.array(dtype=wp.vec3),
                      faces: wp.array(dtype=wp.int32), bary: wp.array(dtype=wp.vec3),
                      coplanar_start: wp.array(dtype=wp.int32),
                      coplanar_faces: wp.array(dtype=wp.int32)) -> int:
    """A face contact counts unless an edge-neighbour that is nearly coplanar (< ~20 degrees, listed
    in ``WallTopology.coplanar_faces``) also has a face contact and is closer (or equally close with a
    lower index): near an edge of a finely faceted, slightly concave wall (the inside of a cylinder)
    the sphere's centre projects into both facets, which must not double the force."""
    for k in range(coplanar_start[t], coplanar_start[t + 1]):
        a = coplanar_faces[k]
        q = closest_on_face(p, a, verts, faces, bary)
        if q[3] == wp.float32(0.0):
            da = wp.length(p - wp.vec3(q[0], q[1], q[2]))
            if da < r:
                if da < dist or (da == dist and a < t):
                    return 0
    return 1


@wp.func
def synced64(a32: wp.vec3, a64: wp.vec3d):
    """The float64 copy, unless the float32 value was written from outside (it no longer rounds to it)."""
    r = wp.vec3(a64)
    if r[0] == a32[0] and r[1] == a32[1] and r[2] == a32[2]:
        return a64
    return wp.vec3d(a32)


@wp.func
def rounds_to(a32: wp.vec3, a64: wp.vec3d) -> int:
    # 1 if the float64 copy still rounds to the float32 value, bitwise and-ed over the components
    r = wp.vec3(a64)
    return int(r[0] == a32[0]) & int(r[1] == a32[1]) & int(r[2] == a32[2])


@wp.func
def written_from_outside(x32: wp.vec3, x64: wp.vec3d, v32: wp.vec3, v64: wp.vec3d, w32: wp.vec3,
                         w64: wp.vec3d) -> bool:
    # some float32 value no longer rounds from its float64 copy (synced64 would replace it)
    return (rounds_to(x32, x64) & rounds_to(v32, v64) & rounds_to(w32, w64)) == 0


@wp.func
def effective_mass(m_a: wp.float32, m_b: wp.float32, inv_a: wp.float32, inv_b: wp.float32) -> wp.float32:
    # m* = 1 / (1/m_a + 1/m_b): a kinematic (fixed) partner counts as infinitely heavy; two kinematic
    # spheres keep m_a m_b / (m_a + m_b)
    inv_sum = inv_a + inv_b
    if inv_sum > wp.float32(0.0):
        return wp.float32(1.0) / inv_sum
    return m_a * m_b / (m_a + m_b)


@functools.lru_cache(maxsize=None)
def contact_kernel(rolling: int, track_energy: bool, gather: bool, kinematics64: bool, wall_totals: bool,
                   rolling_cap: bool = True, ordered: bool = False):
    """The contact kernel specialised for one configuration (compiled once per configuration).

    rolling: a ``ROLLING_*`` model; track_energy: accumulate elastic energy and dissipation per
    sphere; gather: full lists and no float atomics (see the module docstring), else half lists
    and scatter; kinematics64: adopt float32 values written from outside into the float64 state
    (bonded models; the first kernel of a step does it, for the bond kernel and the integrator);
    wall_totals: sum the force on each wall (``Simulation.wall_force_on``); rolling_cap: the cdt
    reversal cap; ordered: thread ``t`` handles sphere ``order[t]`` (a launch in cell order,
    neighbouring threads on neighbouring spheres) and list row ``t``, else sphere and row ``t``.
    """
    ROLL = int(rolling)
    TRACK = 1 if track_energy else 0
    GATHER = bool(gather)
    K64 = bool(kinematics64)
    TOTALS = bool(wall_totals)
    CAP = 1 if rolling_cap else 0
    ORDERED = bool(ordered)

    @wp.func
    def sphere_pair(d: wp.vec3, dist: wp.float32, rsum: wp.float32, ra: wp.float32, rb: wp.float32,
                    va: wp.vec3, vb: wp.vec3, wa: wp.vec3, wb: wp.vec3, ma: wp.float32, mb: wp.float32,
                    inv_ma: wp.float32, inv_mb: wp.float32, inv_ia: wp.float32, inv_ib: wp.float32,
                    e_eff: wp.float32, g_eff: wp.float32, damp: wp.float32, damp_t: wp.float32, mu_s: wp.float32,
                    mu_r: wp.float32, s_in: wp.vec3, m_in: wp.vec3, dt: wp.float32, eta: wp.float32):
        """A touching pair (a, b), d = x_a - x_b, |d| = dist < rsum: the force on a (b gets -f), the
        torques on a and b, the type A rolling torques of a and b, the new shear and rolling springs
        and the energy terms (stored, dissipated normal, tangential, rolling)."""
        delta = rsum - dist
        n = d * (wp.float32(1.0) / dist)
        # lever arms from each centre to the contact point
        aa = ra - wp.float32(0.5) * delta
        ab = rb - wp.float32(0.5) * delta
        v_rel = va - vb - wp.cross(aa * wa + ab * wb, n)
        r_eff = ra * rb / rsum
        m_eff = effective_mass(ma, mb, inv_ma, inv_mb)
        fn, ft, s, fn_abs, es, dn, dtn = hertz_mindlin(n, delta, v_rel, r_eff, m_eff, e_eff, g_eff, damp, damp_t,
                                                       mu_s, s_in, dt, wp.static(TRACK))
        f = fn * n + ft
        nxf = wp.cross(n, ft)
        ta = -aa * nxf
        tb = -ab * nxf
        roll_a = wp.float32(0.0)
        roll_b = wp.float32(0.0)
        m = wp.vec3(0.0)
        dr = wp.float32(0.0)
        if wp.static(ROLL == ROLLING_TYPE_A):
            # EDEM type A: mu_r |Fn| a_i on each sphere, applied against its own spin by the integrator
            roll_a = mu_r * fn_abs * aa
            roll_b = mu_r * fn_abs * ab
        if wp.static(ROLL == ROLLING_TYPE_C):
            sn = wp.float32(2.0) * e_eff * wp.sqrt(r_eff * delta)
            inv_ia_c = inverse_inertia_about_contact(inv_ia, ma, aa)
            inv_ib_c = inverse_inertia_about_contact(inv_ib, mb, ab)
            tau, mk, dr_c = rolling_type_c(n, wa - wb, m_in, sn, r_eff, fn_abs, mu_r,
                                           effective_inertia(inv_ia_c, inv_ib_c), eta, dt)
            m = mk
            ta = ta + tau
            tb = tb - tau
            dr = dr_c
        if wp.static(ROLL == ROLLING_CDT):
            # elastic Hertz force Fn_el = 4/3 E* sqrt(R*) d^1.5 (LIGGGHTS: kn d)
            fn_el = wp.float32(1.3333334) * e_eff * wp.sqrt(r_eff * delta) * delta
            w_rel = wa - wb
            tau = rolling_cdt(n, w_rel, fn_el, r_eff, mu_r, inv_ia + inv_ib, dt, wp.static(CAP))
            ta = ta + tau
            tb = tb - tau
            if wp.static(TRACK != 0):
                dr = -wp.dot(tau, w_rel) * dt
        return f, ta, tb, roll_a, roll_b, s, m, es, dn, dtn, dr

    @wp.kernel(enable_backward=False, module="unique")
    def contact_forces(
        order: wp.array(dtype=wp.int32),
        position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
        angular_velocity: wp.array(dtype=wp.vec3), radius: wp.array(dtype=wp.float32),
        mass: wp.array(dtype=wp.float32), inv_mass: wp.array(dtype=wp.float32),
        inv_inertia: wp.array(dtype=wp.float32), material: wp.array(dtype=wp.int32), active: wp.array(dtype=wp.int32),
        position64: wp.array(dtype=wp.vec3d), velocity64: wp.array(dtype=wp.vec3d),
        angular_velocity64: wp.array(dtype=wp.vec3d),
        # Verlet pair list (row r holds the partners of sphere order[r] at r * row_stride + k * slot_stride)
        nbr_count: wp.array(dtype=wp.int32), nbr_j: wp.array(dtype=wp.int32), nbr_row: int, nbr_slot: int,
        pair_shear: wp.array(dtype=wp.vec3), pair_roll: wp.array(dtype=wp.vec3),
        # wall candidates and history (same layout)
        wall_count: wp.array(dtype=wp.int32), wall_tri: wp.array(dtype=wp.int32), wall_row: int, wall_slot: int,
        wall_shear: wp.array(dtype=wp.vec3), wall_roll: wp.array(dtype=wp.vec3), wall_flag: wp.array(dtype=wp.int32),
        wall_closest: wp.array(dtype=wp.vec4),
        # wall geometry
        verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32), bary: wp.array(dtype=wp.vec3),
        face_wall: wp.array(dtype=wp.int32), face_edges: wp.array(dtype=wp.int32), edge_start: wp.array(dtype=wp.int32),
        edge_faces: wp.array(dtype=wp.int32), vert_start: wp.array(dtype=wp.int32),
        vert_faces: wp.array(dtype=wp.int32), coplanar_start: wp.array(dtype=wp.int32),
        coplanar_faces: wp.array(dtype=wp.int32), wall_material: wp.array(dtype=wp.int32),
        wall_offset: wp.array(dtype=wp.vec3), wall_velocity: wp.array(dtype=wp.vec3),
        # material pair table: E*, G*, damping prefactors (normal, tangential), mu_s, mu_r
        pair_parameters: wp.array(dtype=PAIR_PARAMETERS), n_materials: int,
        dt: wp.float32, rolling_damping_ratio: wp.float32,
        # outputs
        force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3), rolling_torque: wp.array(dtype=wp.float32),
        wall_force: wp.array(dtype=wp.vec3), energy: wp.array(dtype=wp.float64),
        max_overlap_ratio: wp.array(dtype=wp.float32),
    ):
        row = wp.tid()
        i = row
        if wp.static(ORDERED):
            i = order[row]
        if active[i] == 0:
            return
        pi = position[i]
        vi = velocity[i]
        wi = angular_velocity[i]
        if wp.static(K64):
            # adopt float32 values written from outside (insertion, prescribed motion) into the float64 state;
            # written only when one changed (a rare event: storing all three every step cost ~2 ns a sphere)
            if written_from_outside(pi, position64[i], vi, velocity64[i], wi, angular_velocity64[i]):
                position64[i] = synced64(pi, position64[i])
                velocity64[i] = synced64(vi, velocity64[i])
                angular_velocity64[i] = synced64(wi, angular_velocity64[i])
        ri = radius[i]
        mi = mass[i]
        inv_mi = inv_mass[i]
        inv_ii = inv_inertia[i]
        mat_i = material[i] * n_materials
        f_i = wp.vec3(0.0)
        t_i = wp.vec3(0.0)
        roll_i = wp.float32(0.0)
        e_stored = wp.float32(0.0)
        d_n = wp.float32(0.0)
        d_t = wp.float32(0.0)
        d_r = wp.float32(0.0)
        worst = wp.float32(0.0)
        base = row * nbr_row
        for k in range(nbr_count[row]):
            slot = base + k * nbr_slot
            j = nbr_j[slot]
            if active[j] == 0:
                continue  # a removed partner is no obstacle (its slot goes at the next rebuild)
            pj = position[j]
            rj = radius[j]
            # canonical order (gather): the pair is computed as (lower index, higher index) on both sides
            flip = False
            if wp.static(GATHER):
                flip = j < i
            d = pi - pj
            if flip:
                d = pj - pi
            dist2 = wp.length_sq(d)
            rsum = ri + rj
            if dist2 >= rsum * rsum:
                # not touching: the contact history starts afresh at the next touch
                if wp.length_sq(pair_shear[slot]) > wp.float32(0.0):
                    pair_shear[slot] = wp.vec3(0.0)
                if wp.static(ROLL == ROLLING_TYPE_C):
                    pair_roll[slot] = wp.vec3(0.0)
                continue
            dist = wp.sqrt(dist2)
            delta = rsum - dist
            if delta <= wp.float32(0.0) or dist <= wp.float32(0.0):
                continue
            vj = velocity[j]
            wj = angular_velocity[j]
            mj = mass[j]
            inv_mj = inv_mass[j]
            inv_ij = inv_inertia[j]
            idx = mat_i + material[j]
            m_in = wp.vec3(0.0)
            if wp.static(ROLL == ROLLING_TYPE_C):
                m_in = pair_roll[slot]
            # sphere a = i unless flipped
            ra = ri
            rb = rj
            va = vi
            vb = vj
            wa = wi
            wb = wj
            ma = mi
            mb = mj
            ima = inv_mi
            imb = inv_mj
            iia = inv_ii
            iib = inv_ij
            if flip:
                ra = rj
                rb = ri
                va = vj
                vb = vi
                wa = wj
                wb = wi
                ma = mj
                mb = mi
                ima = inv_mj
                imb = inv_mi
                iia = inv_ij
                iib = inv_ii
            pp = pair_parameters[idx]
            f, ta, tb, roll_a, roll_b, s, mk, es, dn, dtn, dr = sphere_pair(
                d, dist, rsum, ra, rb, va, vb, wa, wb, ma, mb, ima, imb, iia, iib, pp[0], pp[1], pp[2], pp[3], pp[4],
                pp[5], pair_shear[slot], m_in, dt, rolling_damping_ratio)
            pair_shear[slot] = s
            if wp.static(ROLL == ROLLING_TYPE_C):
                pair_roll[slot] = mk
            if flip:
                f_i = f_i - f
                t_i = t_i + tb
                roll_i += roll_b
            else:
                f_i = f_i + f
                t_i = t_i + ta
                roll_i += roll_a
                # each pair's energy once, by its lower index
                if wp.static(TRACK != 0):
                    e_stored += es
                    d_n += dn
                    d_t += dtn
                    d_r += dr
            if wp.static(not GATHER):
                wp.atomic_sub(force, j, f)
                wp.atomic_add(torque, j, tb)
                if wp.static(ROLL == ROLLING_TYPE_A):
                    wp.atomic_add(rolling_torque, j, roll_b)
            if delta > worst * wp.min(ri, rj):
                worst = delta / wp.min(ri, rj)

        # ---- walls: pass 1, which candidate contacts count (face/edge/vertex rule)
        wbase = row * wall_row
        nw = wall_count[row]
        for k in range(nw):
            slot = wbase + k * wall_slot
            tri = wall_tri[slot]
            p = pi - wall_offset[face_wall[tri]]
            q = closest_on_face(p, tri, verts, faces, bary)
            wall_closest[slot] = q   # for pass 2
            dist = wp.length(p - wp.vec3(q[0], q[1], q[2]))
            kept = int(0)
            if dist < ri and dist > wp.float32(1.0e-6) * ri:
                feat = int(q[3])
                if feat == 0:
                    kept = face_contact_kept(p, ri, tri, dist, verts, faces, bary, coplanar_start, coplanar_faces)
                else:
                    kept = shared_feature_kept(p, ri, tri, feat, dist, verts, faces, bary, face_edges, edge_start,
                                               edge_faces, vert_start, vert_faces)
            flag = wall_flag[slot] & 1
            wall_flag[slot] = flag | (kept * 2)
        # ---- pass 2: forces of the counted contacts (a new contact inherits the history of a contact
        # with the same wall that just ended, e.g. rolling across a triangle edge)
        for k in range(nw):
            slot = wbase + k * wall_slot
            flag = wall_flag[slot]
            if (flag & 2) != 0:
                tri = wall_tri[slot]
                w = face_wall[tri]
                p = pi - wall_offset[w]
                q = wall_closest[slot]
                dvec = p - wp.vec3(q[0], q[1], q[2])
                dist = wp.length(dvec)
                n = dvec / dist
                delta = ri - dist
                s_in = wall_shear[slot]
                m_in = wp.vec3(0.0)
                if wp.static(ROLL == ROLLING_TYPE_C):
                    m_in = wall_roll[slot]
                if (flag & 1) == 0:
                    for k2 in range(nw):
                        slot2 = wbase + k2 * wall_slot
                        f2 = wall_flag[slot2]
                        if (f2 & 1) != 0 and (f2 & 2) == 0 and face_wall[wall_tri[slot2]] == w:
                            s_in = wall_shear[slot2]
                            wall_shear[slot2] = wp.vec3(0.0)
                            if wp.static(ROLL == ROLLING_TYPE_C):
                                m_in = wall_roll[slot2]
                                wall_roll[slot2] = wp.vec3(0.0)
                            wall_flag[slot2] = 0
                            break
                ai = dist
                v_rel = vi - wp.cross(wi, n) * ai - wall_velocity[w]
                pp = pair_parameters[mat_i + wall_material[w]]
                fn, ft, s, fn_abs, es, dn, dtn = hertz_mindlin(n, delta, v_rel, ri, mi, pp[0], pp[1], pp[2], pp[3],
                                                               pp[4], s_in, dt, wp.static(TRACK))
                wall_shear[slot] = s
                f = fn * n + ft
                ti = -ai * wp.cross(n, ft)
                mu_r = pp[5]
                if wp.static(ROLL == ROLLING_TYPE_A):
                    roll_i += mu_r * fn_abs * ai
                if wp.static(ROLL == ROLLING_TYPE_C):
                    sn = wp.float32(2.0) * pp[0] * wp.sqrt(ri * delta)
                    inv_ii_c = inverse_inertia_about_contact(inv_ii, mi, ai)
                    tau, mk, dr = rolling_type_c(n, wi, m_in, sn, ri, fn_abs, mu_r,
                                                 effective_inertia(inv_ii_c, wp.float32(0.0)),
                                                 rolling_damping_ratio, dt)
                    wall_roll[slot] = mk
                    ti = ti + tau
                    d_r += dr
                if wp.static(ROLL == ROLLING_CDT):
                    # LIGGGHTS against a wall: r_roll = R_i - d/2, elastic force kn d with R* = R_i
                    fn_el = wp.float32(1.3333334) * pp[0] * wp.sqrt(ri * delta) * delta
                    tau = rolling_cdt(n, wi, fn_el, ri - wp.float32(0.5) * delta, mu_r, inv_ii, dt, wp.static(CAP))
                    ti = ti + tau
                    if wp.static(TRACK != 0):
                        d_r += -wp.dot(tau, wi) * dt
                f_i = f_i + f
                t_i = t_i + ti
                if wp.static(TOTALS):
                    wp.atomic_sub(wall_force, w, f)
                if wp.static(TRACK != 0):
                    e_stored += es
                    d_n += dn
                    d_t += dtn
                worst = wp.max(worst, delta / ri)
        # ---- pass 3: counted contacts are 'in contact' for the next step; the others lose their history
        for k in range(nw):
            slot = wbase + k * wall_slot
            if (wall_flag[slot] & 2) != 0:
                wall_flag[slot] = 1
            else:
                wall_shear[slot] = wp.vec3(0.0)
                if wp.static(ROLL == ROLLING_TYPE_C):
                    wall_roll[slot] = wp.vec3(0.0)
                wall_flag[slot] = 0
        if wp.static(GATHER):
            # the whole force on i, summed by its own thread in list order: no clear pass, no atomics
            force[i] = f_i
            torque[i] = t_i
            if wp.static(ROLL == ROLLING_TYPE_A):
                rolling_torque[i] = roll_i
        else:
            wp.atomic_add(force, i, f_i)
            wp.atomic_add(torque, i, t_i)
            if wp.static(ROLL == ROLLING_TYPE_A):
                if roll_i > wp.float32(0.0):
                    wp.atomic_add(rolling_torque, i, roll_i)
        if worst > wp.float32(0.0):
            wp.atomic_max(max_overlap_ratio, 0, worst)
        if wp.static(TRACK != 0):
            energy[4 * i] = wp.float64(e_stored)
            energy[4 * i + 1] = energy[4 * i + 1] + wp.float64(d_n)
            energy[4 * i + 2] = energy[4 * i + 2] + wp.float64(d_t)
            energy[4 * i + 3] = energy[4 * i + 3] + wp.float64(d_r)

    return contact_forces


@wp.kernel(enable_backward=False)
def clear_forces(force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3),
                 rolling_torque: wp.array(dtype=wp.float32), wall_force: wp.array(dtype=wp.vec3), n_walls: int):
    i = wp.tid()
    force[i] = wp.vec3(0.0)
    torque[i] = wp.vec3(0.0)
    rolling_torque[i] = wp.float32(0.0)
    if i == 0:
        for w in range(n_walls):
            wall_force[w] = wp.vec3(0.0)


@wp.func
def strict_sign(x: wp.float32) -> wp.float32:
    r = wp.float32(0.0)
    if x > wp.float32(0.0):
        r = wp.float32(1.0)
    elif x < wp.float32(0.0):
        r = wp.float32(-1.0)
    return r


@wp.func
def cundall_local_damping(f: wp.vec3, v: wp.vec3, alpha: wp.float32) -> wp.vec3:
    # Cundall local damping (Potyondy & Cundall 2004): F_d = -alpha |F_unbalanced| sign(v), per component
    return wp.vec3(-alpha * wp.abs(f[0]) * strict_sign(v[0]), -alpha * wp.abs(f[1]) * strict_sign(v[1]),
                   -alpha * wp.abs(f[2]) * strict_sign(v[2]))


@functools.lru_cache(maxsize=None)
def integrate_kernel(rolling_type_a: bool, track_energy: bool, kinematics64: bool, local_damping: bool,
                     bond_gather: bool, record_motion: bool = True):
    """The integrator specialised for one configuration (see ``contact_kernel``).

    rolling_type_a: apply the type A rolling torque against each sphere's spin; kinematics64: advance
    the float64 state (bonded models) and round it into the float32 arrays; local_damping: Cundall
    local damping of bonded spheres (the unbalanced force: contacts, bonds and gravity);
    bond_gather: add each sphere's bond forces from the per-bond results (its bond list), else the
    bond kernel has added them into ``force``/``torque``; record_motion: record the largest squared
    displacement from the reference positions and the largest squared speed (batched stepping needs
    them; a check after every step does not).
    """
    ROLL_A = bool(rolling_type_a)
    TRACK = bool(track_energy)
    K64 = bool(kinematics64)
    LOCAL = bool(local_damping)
    BONDS = bool(bond_gather)
    RECORD = bool(record_motion)

    @wp.kernel(enable_backward=False, module="unique")
    def integrate(
        position: wp.array(dtype=wp.vec3), velocity: wp.array(dtype=wp.vec3),
        angular_velocity: wp.array(dtype=wp.vec3), force: wp.array(dtype=wp.vec3),
        torque: wp.array(dtype=wp.vec3), rolling_torque: wp.array(dtype=wp.float32), mass: wp.array(dtype=wp.float32),
        inv_mass: wp.array(dtype=wp.float32), inv_inertia: wp.array(dtype=wp.float32), body: wp.array(dtype=wp.int32),
        active: wp.array(dtype=wp.int32), reference_position: wp.array(dtype=wp.vec3),
        gravity: wp.vec3, dt: wp.float32, domain_lower: wp.vec3, domain_upper: wp.vec3,
        rebuild_threshold_sq: wp.array(dtype=wp.float32), rebuild_flag: wp.array(dtype=wp.int32),
        removed_count: wp.array(dtype=wp.int32), energy: wp.array(dtype=wp.float64),
        max_displacement_sq: wp.array(dtype=wp.float32), max_speed_sq: wp.array(dtype=wp.float32),
        position64: wp.array(dtype=wp.vec3d),
        velocity64: wp.array(dtype=wp.vec3d), angular_velocity64: wp.array(dtype=wp.vec3d),
        bond_start: wp.array(dtype=wp.int32), bond_entries: wp.array(dtype=wp.int32),
        bond_force: wp.array(dtype=wp.vec3), bond_torque_i: wp.array(dtype=wp.vec3),
        bond_torque_j: wp.array(dtype=wp.vec3), local_alpha: wp.float32,
    ):
        i = wp.tid()
        if active[i] == 0:
            return
        f = force[i]
        t = torque[i]
        if wp.static(BONDS):
            # this sphere's bonds, in bond-list order: entry = 2 b + side (0: the bond's i, 1: its j)
            for e in range(bond_start[i], bond_start[i + 1]):
                code = bond_entries[e]
                b = code >> 1
                if (code & 1) == 0:
                    f = f + bond_force[b]
                    t = t + bond_torque_i[b]
                else:
                    f = f - bond_force[b]
                    t = t + bond_torque_j[b]
            force[i] = f
            torque[i] = t
        inv_m = inv_mass[i]
        inv_i = inv_inertia[i]
        if wp.static(LOCAL):
            if body[i] >= 0 and inv_m != wp.float32(0.0):
                f = f + cundall_local_damping(f + gravity * mass[i], velocity[i], local_alpha)
                t = t + cundall_local_damping(t, angular_velocity[i], local_alpha)
                force[i] = f
                torque[i] = t
        m_roll = wp.float32(0.0)
        if wp.static(ROLL_A):
            m_roll = rolling_torque[i]
        x = wp.vec3(0.0)
        v = wp.vec3(0.0)
        if wp.static(K64):
            # the same step in float64 state: v += dt a, w += dt T / I, x += dt v (increments in float32);
            # the float64 state was synced with the float32 arrays this step (by the contact kernel)
            v64 = velocity64[i]
            if inv_m > wp.float32(0.0):
                v64 = v64 + wp.vec3d(dt * (f * inv_m + gravity))
            w64 = angular_velocity64[i] + wp.vec3d(dt * t * inv_i)
            if wp.static(ROLL_A):
                if m_roll > wp.float32(0.0) and inv_i > wp.float32(0.0):
                    wn = wp.length(w64)
                    if wn > wp.float64(0.0):
                        dw = wp.min(wp.float64(dt * m_roll * inv_i), wn)
                        w_new = w64 * ((wn - dw) / wn)
                        if wp.static(TRACK):
                            energy[4 * i + 3] = energy[4 * i + 3] + wp.float64(0.5) * (
                                wn * wn - wp.length_sq(w_new)) / wp.float64(inv_i)
                        w64 = w_new
            x64 = position64[i] + wp.float64(dt) * v64
            velocity64[i] = v64
            angular_velocity64[i] = w64
            position64[i] = x64
            v = wp.vec3(v64)
            x = wp.vec3(x64)
            velocity[i] = v
            angular_velocity[i] = wp.vec3(w64)
            position[i] = x
        else:
            # symplectic Euler (leapfrog): v(n+1/2) = v(n-1/2) + dt a(n); x(n+1) = x(n) + dt v(n+1/2)
            # inverse mass 0 = kinematic (fixed, or moving at its set velocity): no force, no gravity
            v = velocity[i]
            if inv_m > wp.float32(0.0):
                v = v + dt * (f * inv_m + gravity)
            w = angular_velocity[i] + dt * t * inv_i
            if wp.static(ROLL_A):
                if m_roll > wp.float32(0.0) and inv_i > wp.float32(0.0):
                    # EDEM rolling friction type A: -mu_r Fn a w_hat, limited so the spin stops but never reverses
                    wn = wp.length(w)
                    if wn > wp.float32(0.0):
                        dw = wp.min(dt * m_roll * inv_i, wn)
                        w_new = w * ((wn - dw) / wn)
                        if wp.static(TRACK):
                            energy[4 * i + 3] = energy[4 * i + 3] + wp.float64(
                                wp.float32(0.5) * (wn * wn - wp.length_sq(w_new)) / inv_i)
                        w = w_new
            x = position[i] + dt * v
            velocity[i] = v
            angular_velocity[i] = w
            position[i] = x
        # a sphere outside the domain is removed; one that moved past the Verlet threshold asks for a rebuild
        if (x[0] < domain_lower[0] or x[1] < domain_lower[1] or x[2] < domain_lower[2] or x[0] > domain_upper[0]
                or x[1] > domain_upper[1] or x[2] > domain_upper[2]):
            active[i] = 0
            wp.atomic_add(removed_count, 0, 1)
            rebuild_flag[0] = 1
        else:
            disp2 = wp.length_sq(x - reference_position[i])
            if disp2 > rebuild_threshold_sq[0]:
                rebuild_flag[0] = 1
            if wp.static(RECORD):
                # the motion a batch of steps without host checks must stay within (see Simulation.step)
                wp.atomic_max(max_displacement_sq, 0, disp2)
                wp.atomic_max(max_speed_sq, 0, wp.length_sq(v))

    return integrate


@wp.kernel(enable_backward=False)
def advance_walls(wall_base: wp.array(dtype=wp.vec3), wall_velocity: wp.array(dtype=wp.vec3),
                  wall_steps: wp.array(dtype=wp.int32), dt: wp.float32, wall_offset: wp.array(dtype=wp.vec3)):
    w = wp.tid()
    # offset(t) = base + v (k dt): no accumulated rounding from adding v dt every step
    k = wall_steps[w] + 1
    wall_steps[w] = k
    wall_offset[w] = wall_base[w] + wall_velocity[w] * (wp.float32(k) * dt)
