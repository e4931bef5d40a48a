"""The parallel-bond kernel of ``demcal.dem.bonds`` for the CPU, eight bonds a thread in SIMD lanes.

Warp's CPU backend runs a kernel as one serial loop over its threads, and the scalar bond kernel
(``bonds.bond_kernel``: ~300 floating-point operations a bond, partly packed into vec3 SIMD by the
compiler) is bound by the core's instruction rate, not by memory. This kernel does the same
arithmetic on eight consecutive bonds at once, each quantity an 8-lane float (double for the
float64 relative motion) vector: the loads and stores of the spheres and of the bond state stay
per bond (the spheres' indices differ per lane), everything between them runs once per eight bonds
in AVX registers. The rare branches of the scalar kernel (a spin of more than 0.01 rad in one step,
a normal that turned by more than 120 degrees, a breaking bond, a bond with coincident centres)
are taken per lane after the vector part. The forces and torques are added to the spheres lane
by lane in bond order, so every sphere sums its bond forces in the same order as the scalar kernel.

Same physics as ``bonds.bond_kernel`` (float64 kinematics, scatter, no bond damping): the values
agree to float rounding (the compiler contracts multiply-adds in its own places). Used by
``Simulation`` on the CPU when the bonds scatter, bond damping is off and the model carries the
float64 state; every other configuration, and CUDA, uses ``bonds.bond_kernel``.
"""

from __future__ import annotations

import functools

import warp as wp

LANES = 8


def cpu_contracted_options() -> dict:
    """Module options of the bond kernel: Warp's CPU flags plus fused multiply-adds across statements.

    Warp's code generator writes every operation as a statement of its own, so the CPU compiler
    fuses none of them into FMAs (``-ffp-contract=on`` works inside one statement); nvcc contracts
    across statements by default, so this gives the CPU build the FMAs a CUDA build already has
    (measured: ~9 % of the scalar bond kernel on the CPU). Values differ from unfused ones in the last bit.
    Warp's default cap on the SLP vectoriser's recursion depth (4) is lifted back to LLVM's (12):
    the vec3 arithmetic of a bond packs better (~3 %).
    """
    flags = wp.config.cpu_compiler_flags
    flags = "-march=native" if flags is None else flags.replace("-mllvm=-slp-recursion-max-depth=4", "")
    return {"cpu_compiler_flags": " ".join((flags + " -ffp-contract=fast").split())}


_SNIPPET = r"""
#if !defined(__CUDA_ARCH__)
typedef float f8 __attribute__((ext_vector_type(8)));
typedef double d8 __attribute__((ext_vector_type(8)));
typedef int i8 __attribute__((ext_vector_type(8)));
struct v3f { f8 x, y, z; };
struct v3d { d8 x, y, z; };
auto add = [](const v3f& a, const v3f& b) { return v3f{a.x + b.x, a.y + b.y, a.z + b.z}; };
auto sub = [](const v3f& a, const v3f& b) { return v3f{a.x - b.x, a.y - b.y, a.z - b.z}; };
auto mul = [](const v3f& a, f8 s) { return v3f{a.x * s, a.y * s, a.z * s}; };
auto dot = [](const v3f& a, const v3f& b) { return a.x * b.x + a.y * b.y + a.z * b.z; };
auto cross = [](const v3f& a, const v3f& b) {
    return v3f{a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; };
auto crossd = [](const v3d& a, const v3d& b) {
    return v3d{a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x}; };
auto subd = [](const v3d& a, const v3d& b) { return v3d{a.x - b.x, a.y - b.y, a.z - b.z}; };
auto addd = [](const v3d& a, const v3d& b) { return v3d{a.x + b.x, a.y + b.y, a.z + b.z}; };
auto tof = [](const v3d& a) {
    return v3f{__builtin_convertvector(a.x, f8), __builtin_convertvector(a.y, f8), __builtin_convertvector(a.z, f8)}; };

const int* pairs = (const int*)bond_pairs.data;
int* bact = (int*)bond_active.data;
const int* sact = (const int*)active.data;
float* bnorm = (float*)bond_normal.data;
float* bfn = (float*)bond_normal_force_s.data;
float* bft = (float*)bond_shear_force.data;
float* bmn = (float*)bond_twist_moment_s.data;
float* bmt = (float*)bond_bend_moment.data;
const float* bsn = (const float*)bond_normal_stiffness.data;
const float* bst = (const float*)bond_shear_stiffness.data;
const float* bcn = (const float*)bond_critical_normal_stress.data;
const float* bcs = (const float*)bond_critical_shear_stress.data;
const float* brb = (const float*)bond_radius.data;
const float* rad = (const float*)radius.data;
const double* x64 = (const double*)position64.data;
const double* u64 = (const double*)velocity64.data;
const double* w64 = (const double*)angular_velocity64.data;
float* frc = (float*)force.data;
float* trq = (float*)torque.data;

// the lanes: bond b0 + k, skipped (ok 0) past the end, when broken, or when a sphere left the domain
int I[8], J[8], ok[8];
int any = 0;
_Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
    const int b = b0 + k;
    I[k] = 0; J[k] = 0; ok[k] = 0;
    if (b < n_bonds && bact[b] != 0) {
        const int i = pairs[2 * b] & 0x7FFFFFFF;
        const int j = pairs[2 * b + 1] & 0x7FFFFFFF;
        if (sact[i] == 0 || sact[j] == 0) {
            bact[b] = 0;  // a sphere left the domain: its bonds go with it
        } else {
            I[k] = i; J[k] = j; ok[k] = 1; any = 1;
        }
    }
}
if (any) {
// per-lane values (a lane past the end reads sphere 0 twice and bond b0: never stored), loaded in the
// order they are used so that few are live at once
auto gd = [&](const double* base, const int* idx) {
    v3d r;
    _Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
        const double* p = base + 3 * idx[k]; r.x[k] = p[0]; r.y[k] = p[1]; r.z[k] = p[2];
    }
    return r; };
const bool full = b0 + 8 <= n_bonds;
auto gb = [&](const float* base) {
    f8 r;
    if (full) {
        __builtin_memcpy(&r, base + b0, sizeof(r));
    } else {
        _Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) r[k] = base[b0 + k < n_bonds ? b0 + k : b0];
    }
    return r; };
auto gb3 = [&](const float* base) {
    v3f r;
    if (full) {
        f8 r0, r1, r2;
        __builtin_memcpy(&r0, base + 3 * b0, sizeof(r0));
        __builtin_memcpy(&r1, base + 3 * b0 + 8, sizeof(r1));
        __builtin_memcpy(&r2, base + 3 * b0 + 16, sizeof(r2));
        r.x = __builtin_shufflevector(__builtin_shufflevector(r0, r1, 0, 3, 6, 9, 12, 15, -1, -1), r2,
                                      0, 1, 2, 3, 4, 5, 10, 13);
        r.y = __builtin_shufflevector(__builtin_shufflevector(r0, r1, 1, 4, 7, 10, 13, -1, -1, -1), r2,
                                      0, 1, 2, 3, 4, 8, 11, 14);
        r.z = __builtin_shufflevector(__builtin_shufflevector(r0, r1, 2, 5, 8, 11, 14, -1, -1, -1), r2,
                                      0, 1, 2, 3, 4, 9, 12, 15);
    } else {
        _Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
            const float* p = base + 3 * (b0 + k < n_bonds ? b0 + k : b0);
            r.x[k] = p[0]; r.y[k] = p[1]; r.z[k] = p[2];
        }
    }
    return r; };
// geometry in float32, the rigid part of the relative velocity in float64 (as bonds.bond_kernel)
const v3d d64 = subd(gd(x64, J), gd(x64, I));
const v3f d = tof(d64);
const f8 dist = __builtin_elementwise_sqrt(dot(d, d));
const v3f n = mul(d, 1.0f / dist);
f8 ri, rj;
_Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) { ri[k] = rad[I[k]]; rj[k] = rad[J[k]]; }
const v3f ci = mul(n, ri + 0.5f * (dist - ri - rj));
const v3d wj = gd(w64, J);
const v3f v_rig = tof(addd(subd(gd(u64, I), gd(u64, J)), crossd(wj, d64)));
const v3d wi = gd(w64, I);
const v3f w_rel = tof(subd(wi, wj));
const v3f w_sum = tof(addd(wi, wj));
const v3f v_rel = add(v_rig, cross(w_rel, ci));
const f8 vn_s = dot(v_rel, n);
const v3f vt = sub(v_rel, mul(n, vn_s));
const f8 wn_s = dot(w_rel, n);
const v3f wt = sub(w_rel, mul(n, wn_s));
const f8 rb = gb(brb);
const f8 rb2 = rb * rb;
const f8 area = 3.141592653589793f * rb2;

// the carry: the mean spin's cos/sin (series below 0.01 rad), the smallest rotation from a to n
const f8 phi = 0.5f * dot(w_sum, n) * dt;
const f8 p2 = phi * phi;
f8 c = 1.0f - p2 * (0.5f - p2 * (1.0f / 24.0f));
f8 s = phi * (1.0f - p2 * ((1.0f / 6.0f) - p2 * (1.0f / 120.0f)));
_Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
    if (ok[k] && !(p2[k] < 1.0e-4f)) { c[k] = wp::cos(phi[k]); s[k] = wp::sin(phi[k]); }
}
const v3f a = gb3(bnorm);
const f8 cos_an = dot(a, n);
const f8 h = 1.0f / (1.0f + cos_an);
const v3f ab = add(a, n);
const v3f v = cross(a, n);
auto turn = [&](const v3f& u) {
    const f8 q = dot(u, n) * h;
    return add(mul(sub(u, mul(ab, q)), c), mul(add(cross(n, u), mul(v, q)), s)); };
const v3f ft0 = gb3(bft), mt0 = gb3(bmt);
v3f ft = turn(ft0);
v3f mt = turn(mt0);
_Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
    if (ok[k] && !(cos_an[k] > -0.5f)) {
        // the normal turned by more than 120 degrees in one step (never in a sane run): project instead
        const wp::vec3 nk(n.x[k], n.y[k], n.z[k]);
        for (int w = 0; w < 2; ++w) {
            const v3f& u0 = w == 0 ? ft0 : mt0;
            const wp::vec3 u(u0.x[k], u0.y[k], u0.z[k]);
            const float un = wp::dot(u, nk);
            const float ul2 = wp::length_sq(u);
            const float pl2 = ul2 - un * un;
            float kk = 1.0f;
            if (pl2 > 0.0f) kk = wp::sqrt(ul2 / pl2);
            const wp::vec3 r = (u - nk * un) * (c[k] * kk) + wp::cross(nk, u) * (s[k] * kk);
            v3f& o = w == 0 ? ft : mt;
            o.x[k] = r[0]; o.y[k] = r[1]; o.z[k] = r[2];
        }
    }
}

// Potyondy-Cundall increments, then the breakage test (both sides times A R, as bonds.bond_kernel)
const f8 sn_a_dt = gb(bsn) * (area * dt);
const f8 st_a_dt = gb(bst) * (area * dt);
const f8 fn_s = gb(bfn) - vn_s * sn_a_dt;
ft = sub(ft, mul(vt, st_a_dt));
const f8 mn_s = gb(bmn) - wn_s * (st_a_dt * (0.5f * rb2));
mt = sub(mt, mul(wt, sn_a_dt * (0.25f * rb2)));
const f8 area_r = area * rb;
const f8 normal_room = gb(bcn) * area_r - fn_s * rb;
const f8 shear_room = gb(bcs) * area_r - 2.0f * __builtin_elementwise_abs(mn_s);
const i8 broken = (normal_room < 0.0f) | (16.0f * dot(mt, mt) > normal_room * normal_room)
                  | (shear_room < 0.0f) | (rb * rb * dot(ft, ft) > shear_room * shear_room);
const v3f f = add(mul(n, fn_s), ft);
const v3f m = add(mul(n, mn_s), mt);
const v3f t_i = add(m, cross(ci, f));
const v3f t_j = sub(cross(d, f), t_i);

// the force on i (reaction on j) and both torques, added lane by lane in bond order
auto scatter = [&](int k) {
    float* fi = frc + 3 * I[k]; float* fj = frc + 3 * J[k];
    fi[0] += f.x[k]; fi[1] += f.y[k]; fi[2] += f.z[k];
    fj[0] -= f.x[k]; fj[1] -= f.y[k]; fj[2] -= f.z[k];
    float* ti = trq + 3 * I[k]; float* tj = trq + 3 * J[k];
    ti[0] += t_i.x[k]; ti[1] += t_i.y[k]; ti[2] += t_i.z[k];
    tj[0] += t_j.x[k]; tj[1] += t_j.y[k]; tj[2] += t_j.z[k]; };
int all_kept = full;
_Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) all_kept &= ok[k] & !(dist[k] <= 0.0f) & (broken[k] == 0);
if (all_kept) {
    // eight intact bonds: the state stored as vectors (SoA to AoS by shuffles)
    auto put3 = [&](float* base, const v3f& u) {
        const f8 r0 = __builtin_shufflevector(__builtin_shufflevector(u.x, u.y, 0, 8, -1, 1, 9, -1, 2, 10), u.z,
                                              0, 1, 8, 3, 4, 9, 6, 7);
        const f8 r1 = __builtin_shufflevector(__builtin_shufflevector(u.x, u.y, -1, 3, 11, -1, 4, 12, -1, 5), u.z,
                                              10, 1, 2, 11, 4, 5, 12, 7);
        const f8 r2 = __builtin_shufflevector(__builtin_shufflevector(u.x, u.y, 13, -1, 6, 14, -1, 7, 15, -1), u.z,
                                              0, 13, 2, 3, 14, 5, 6, 15);
        __builtin_memcpy(base + 3 * b0, &r0, sizeof(r0));
        __builtin_memcpy(base + 3 * b0 + 8, &r1, sizeof(r1));
        __builtin_memcpy(base + 3 * b0 + 16, &r2, sizeof(r2)); };
    put3(bnorm, n);
    put3(bft, ft);
    put3(bmt, mt);
    __builtin_memcpy(bfn + b0, &fn_s, sizeof(fn_s));
    __builtin_memcpy(bmn + b0, &mn_s, sizeof(mn_s));
    _Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) scatter(k);
} else {
    // per lane: skipped, broken (for good: the stored state zeroed) or intact
    _Pragma("clang loop unroll(full)") for (int k = 0; k < 8; ++k) {
        if (!ok[k] || dist[k] <= 0.0f) continue;  // coincident centres: nothing stored (as bonds.bond_kernel)
        const int b = b0 + k;
        if (broken[k]) {
            bact[b] = 0;
            bfn[b] = 0.0f; bmn[b] = 0.0f;
            bft[3 * b] = 0.0f; bft[3 * b + 1] = 0.0f; bft[3 * b + 2] = 0.0f;
            bmt[3 * b] = 0.0f; bmt[3 * b + 1] = 0.0f; bmt[3 * b + 2] = 0.0f;
            continue;
        }
        bnorm[3 * b] = n.x[k]; bnorm[3 * b + 1] = n.y[k]; bnorm[3 * b + 2] = n.z[k];
        bfn[b] = fn_s[k]; bmn[b] = mn_s[k];
        bft[3 * b] = ft.x[k]; bft[3 * b + 1] = ft.y[k]; bft[3 * b + 2] = ft.z[k];
        bmt[3 * b] = mt.x[k]; bmt[3 * b + 1] = mt.y[k]; bmt[3 * b + 2] = mt.z[k];
        scatter(k);
    }
}
}
#endif
"""


@wp.func_native(_SNIPPET)
def _eight_bonds(
    b0: int, n_bonds: int,
    bond_pairs: wp.array(dtype=wp.vec2i), bond_active: wp.array(dtype=wp.int32),
    bond_normal: wp.array(dtype=wp.vec3), bond_normal_force_s: wp.array(dtype=wp.float32),
    bond_shear_force: wp.array(dtype=wp.vec3), bond_twist_moment_s: wp.array(dtype=wp.float32),
    bond_bend_moment: wp.array(dtype=wp.vec3),
    bond_normal_stiffness: wp.array(dtype=wp.float32), bond_shear_stiffness: wp.array(dtype=wp.float32),
    bond_critical_normal_stress: wp.array(dtype=wp.float32),
    bond_critical_shear_stress: wp.array(dtype=wp.float32), bond_radius: wp.array(dtype=wp.float32),
    radius: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32),
    position64: wp.array(dtype=wp.vec3d), velocity64: wp.array(dtype=wp.vec3d),
    angular_velocity64: wp.array(dtype=wp.vec3d), dt: wp.float32,
    force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3),
): ...


@functools.lru_cache(maxsize=None)
def bond_lanes_kernel():
    """The eight-lane CPU bond kernel (thread g: bonds 8 g .. 8 g + 7); compiled once."""
    @wp.kernel(enable_backward=False, module="unique", module_options=cpu_contracted_options())
    def parallel_bond_forces(
        n_bonds: int,
        bond_pairs: wp.array(dtype=wp.vec2i), bond_active: wp.array(dtype=wp.int32),
        bond_normal: wp.array(dtype=wp.vec3), bond_normal_force_s: wp.array(dtype=wp.float32),
        bond_shear_force: wp.array(dtype=wp.vec3), bond_twist_moment_s: wp.array(dtype=wp.float32),
        bond_bend_moment: wp.array(dtype=wp.vec3),
        bond_normal_stiffness: wp.array(dtype=wp.float32), bond_shear_stiffness: wp.array(dtype=wp.float32),
        bond_critical_normal_stress: wp.array(dtype=wp.float32),
        bond_critical_shear_stress: wp.array(dtype=wp.float32), bond_radius: wp.array(dtype=wp.float32),
        radius: wp.array(dtype=wp.float32), active: wp.array(dtype=wp.int32),
        position64: wp.array(dtype=wp.vec3d), velocity64: wp.array(dtype=wp.vec3d),
        angular_velocity64: wp.array(dtype=wp.vec3d), dt: wp.float32,
        force: wp.array(dtype=wp.vec3), torque: wp.array(dtype=wp.vec3),
    ):
        g = wp.tid()
        _eight_bonds(g * LANES, n_bonds, bond_pairs, bond_active, bond_normal, bond_normal_force_s,
                     bond_shear_force, bond_twist_moment_s, bond_bend_moment, bond_normal_stiffness,
                     bond_shear_stiffness, bond_critical_normal_stress, bond_critical_shear_stress, bond_radius,
                     radius, active, position64, velocity64, angular_velocity64, dt, force, torque)

    return parallel_bond_forces


def lanes_inputs(sim) -> list:
    st, model = sim.state, sim.model
    return [int(st.n_bonds_used), model.bond_pairs, st.bond_active, st.bond_normal, st.bond_normal_force_s,
            st.bond_shear_force, st.bond_twist_moment_s, st.bond_bend_moment, model.bond_normal_stiffness,
            model.bond_shear_stiffness, model.bond_critical_normal_stress, model.bond_critical_shear_stress,
            model.bond_radius, model.radius, st.active, st.position64, st.velocity64, st.angular_velocity64,
            float(sim.dt), st.force, st.torque]


def usable(sim, gather: bool) -> bool:
    """Whether the lanes kernel serves this simulation's bond step (CPU, scatter, no bond damping,
    float64 state, contiguous arrays)."""
    st = sim.state
    if not sim.device.is_cpu or gather or sim.bond_damping_ratio > 0.0 or not st.kinematics64:
        return False
    arrays = [a for a in lanes_inputs(sim) if isinstance(a, wp.array)]
    return all(a.is_contiguous for a in arrays)


def dim(n_bonds: int) -> int:
    return (int(n_bonds) + LANES - 1) // LANES
