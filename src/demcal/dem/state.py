"""Builder -> Model (parameters) -> State (per-step arrays), the shape of ``warp.sim``.

``ModelBuilder`` collects materials, interactions, spheres, bonds and walls (numpy, SI);
``finalize(device)`` returns a :class:`Model` whose ``state()`` creates the structure-of-arrays
:class:`State` on a Warp device. ``demcal.dem.Simulation`` steps it. As in ``warp.sim``, the
per-sphere and per-bond constants live in the Model, what changes every step in the State.

Per-sphere constants (``Model``, length ``model.capacity``; written at finalize and when
``Simulation.insert_spheres`` fills reserved slots):

============================  ===================  ==========================================
name                          dtype                meaning
============================  ===================  ==========================================
``radius``                    wp.float32           m
``mass``, ``inv_mass``        wp.float32           kg, 1/kg (0 for a free slot; inv_mass 0 = kinematic)
``inv_inertia``               wp.float32           1/(kg m^2), solid sphere 2/5 m r^2 (0 = kinematic spin)
``material``                  wp.int32             index into ``model.materials``
``body``                      wp.int32             bonded body id (>= 0) or -1 (free sphere)
============================  ===================  ==========================================

Particle arrays (``State``, length ``model.capacity``; slots >= ``sim.n_used`` and slots
with ``active == 0`` are free and must be ignored):

============================  ===================  ==========================================
name                          dtype                meaning
============================  ===================  ==========================================
``position``                  wp.vec3 (float32)    centre, m
``velocity``                  wp.vec3              m/s
``angular_velocity``          wp.vec3              rad/s
``force``                     wp.vec3              N, reset to 0 each step, contacts add
``torque``                    wp.vec3              N m, reset to 0 each step
``active``                    wp.int32             1 active, 0 free/removed slot
============================  ===================  ==========================================

Models with bonds (``model.bond_capacity > 0``) also carry a float64 copy of the kinematics,
``position64``, ``velocity64``, ``angular_velocity64`` (wp.vec3d, length ``capacity``; length 1
otherwise): the integrator advances them in float64 and rounds them into the float32 arrays,
and the bond kernel takes its relative motion from them, so a rigidly moving leaf stores bond
forces at float64 rounding (float32 velocities alone leave a random walk ~1e-7 |v| per step).
A float32 value written from outside (insertion, a prescribed velocity) differs from the
rounded float64 copy and is adopted, once per step by the contact kernel (the first of a step);
write the float32 arrays between steps, not inside one.

Bonds (length ``model.bond_capacity``; slots >= ``sim.n_bonds_used`` are unused). Constants in
the Model:

============================  ===================  ==========================================
``bond_pairs``                wp.vec2i, (B,)       global sphere indices i, j
``bond_normal_stiffness``     wp.float32           Sn, N/m^3
``bond_shear_stiffness``      wp.float32           St, N/m^3
``bond_critical_normal_stress``  wp.float32        Pa
``bond_critical_shear_stress``   wp.float32        Pa
``bond_radius``               wp.float32           m (smaller sphere radius * radius_scale)
``bond_length``               wp.float32           centre distance when bonded, m
============================  ===================  ==========================================

and the state of each bond in the State (the parallel-bond kernel of ``demcal.dem.bonds``,
between the contact forces and the integration, READ/WRITEs them):

============================  ===================  ==========================================
``bond_active``               wp.int32, (B,)       1 intact, 0 broken or unused
``bond_normal``               wp.vec3              unit normal i -> j of the bond's last update
``bond_normal_force_s``       wp.float32           accumulated normal force on i along ``bond_normal``,
                                                   N (> 0: stretched, pulls i towards j)
``bond_shear_force``          wp.vec3              accumulated shear force on i, N
``bond_twist_moment_s``       wp.float32           accumulated twisting moment on i along
                                                   ``bond_normal``, N m
``bond_bend_moment``          wp.vec3              accumulated bending moment on i, N m
============================  ===================  ==========================================

``bond_normal_force`` and ``bond_twist_moment`` (wp.vec3, (B,)) are the normal force and twisting
moment as vectors, ``bond_normal * bond_normal_force_s`` and ``bond_normal * bond_twist_moment_s``
(the float32 products the bond kernel applies): read-only copies made on each access.

Each bond adds its force/torque to i and the reaction to j (scatter) or writes them per bond
for the integrator to sum per sphere (gather). Hertz-Mindlin contacts between two spheres of
the same body (``body[i] == body[j] >= 0``) are skipped unless
``Simulation(same_body_contacts=True)``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import warp as wp

from demcal.dem.materials import (BondParameters, Interaction, Material, damping_prefactor,
                                  effective_shear_modulus, effective_youngs_modulus)
from demcal.dem.walls import WallMesh, WallTopology, as_wall_mesh, barycentric_gradients, build_topology
from demcal.errors import DemcalError


def _vec3_rows(values, n: int, field_name: str, default: float = 0.0) -> np.ndarray:
    if values is None:
        return np.full((n, 3), default, dtype=np.float64)
    a = np.asarray(values, dtype=np.float64)
    if a.shape == (3,):
        a = np.tile(a, (n, 1))
    if a.shape != (n, 3):
        raise DemcalError(f"must have shape ({n}, 3), got {a.shape}", field=field_name)
    if not np.all(np.isfinite(a)):
        raise DemcalError("contains NaN or inf", field=field_name)
    return a


@dataclass
class SphereBlock:
    """Numpy description of spheres (builder side)."""

    positions: np.ndarray
    radii: np.ndarray
    material: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray
    body_ids: np.ndarray


def sphere_block(materials_by_name: dict[str, int], materials: list[Material], positions, radii, material,
                 velocities=None, angular_velocities=None, body_ids=None) -> SphereBlock:
    """Validate one block of spheres (shared by the builder and run-time insertion)."""
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 2 or pos.shape[1] != 3:
        raise DemcalError(f"must have shape (N, 3), got {pos.shape}", field="spheres.positions")
    n = pos.shape[0]
    pos = _vec3_rows(pos, n, "spheres.positions")
    r = np.asarray(radii, dtype=np.float64)
    if r.ndim == 0:
        r = np.full(n, float(r))
    if r.shape != (n,):
        raise DemcalError(f"must have shape ({n},), got {r.shape}", field="spheres.radii")
    if n and (not np.all(np.isfinite(r)) or r.min() <= 0):
        raise DemcalError("every radius must be > 0 (metres)", field="spheres.radii")
    if isinstance(material, str):
        if material not in materials_by_name:
            raise DemcalError(f"unknown material {material!r}; add it with add_material first "
                              f"(known: {sorted(materials_by_name)})", field="spheres.material")
        mat = np.full(n, materials_by_name[material], dtype=np.int32)
    else:
        mat = np.asarray(material, dtype=np.int32).reshape(-1)
        if mat.shape != (n,) or (n and (mat.min() < 0 or mat.max() >= len(materials))):
            raise DemcalError("material ids must be valid indices, one per sphere", field="spheres.material")
    vel = _vec3_rows(velocities, n, "spheres.velocities")
    ang = _vec3_rows(angular_velocities, n, "spheres.angular_velocities")
    body = np.full(n, -1, dtype=np.int32) if body_ids is None else np.asarray(body_ids, dtype=np.int32).reshape(-1)
    if body.shape != (n,):
        raise DemcalError(f"must have shape ({n},)", field="spheres.body_ids")
    return SphereBlock(pos, r, mat, vel, ang, body)


class ModelBuilder:
    """Collects the description of a DEM model; ``finalize(device)`` returns a :class:`Model`."""

    def __init__(self, gravity=(0.0, 0.0, -9.81)):
        self.gravity = tuple(float(g) for g in gravity)
        self.materials: list[Material] = []
        self.material_index: dict[str, int] = {}
        self.interactions: dict[tuple[int, int], Interaction] = {}
        self.blocks: list[SphereBlock] = []
        self.bond_pairs: list[np.ndarray] = []
        self.bond_param_rows: list[np.ndarray] = []
        self.walls: list[WallMesh] = []
        self.capacity = 0
        self.bond_capacity = 0
        self.domain: tuple[np.ndarray, np.ndarray] | None = None
        self._n_spheres = 0

    # -- materials -------------------------------------------------------------------------
    def add_material(self, material: Material) -> int:
        if material.name in self.material_index:
            raise DemcalError(f"material {material.name!r} is defined twice; give each material a unique name",
                              field="material.name")
        self.material_index[material.name] = len(self.materials)
        self.materials.append(material)
        return self.material_index[material.name]

    def _mat(self, name: str, key: str) -> int:
        if name not in self.material_index:
            raise DemcalError(f"unknown material {name!r}; add it with add_material first "
                              f"(known: {sorted(self.material_index)})", field=key)
        return self.material_index[name]

    def set_interaction(self, material_a: str, material_b: str, interaction: Interaction) -> None:
        a, b = self._mat(material_a, "interaction.material_a"), self._mat(material_b, "interaction.material_b")
        self.interactions[(min(a, b), max(a, b))] = interaction

    # -- spheres ---------------------------------------------------------------------------
    def add_spheres(self, positions, radii, material: str = None, velocities=None, angular_velocities=None,
                    body_ids=None) -> np.ndarray:
        if material is None:
            raise DemcalError("give the material name of the spheres", field="spheres.material")
        blk = sphere_block(self.material_index, self.materials, positions, radii, material, velocities,
                           angular_velocities, body_ids)
        start = self._n_spheres
        self.blocks.append(blk)
        self._n_spheres += len(blk.radii)
        return np.arange(start, self._n_spheres)

    @property
    def n_spheres(self) -> int:
        return self._n_spheres

    def add_bonds(self, pairs, params: BondParameters) -> np.ndarray:
        p = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if len(p) and (p.min() < 0 or p.max() >= self._n_spheres or np.any(p[:, 0] == p[:, 1])):
            raise DemcalError("bond pairs must index two different spheres already added",
                              field="bonds.pairs")
        if not isinstance(params, BondParameters):
            raise DemcalError("params must be a BondParameters", field="bonds.params")
        start = sum(len(x) for x in self.bond_pairs)
        self.bond_pairs.append(p.astype(np.int32))
        self.bond_param_rows.append(np.tile(bond_param_row(params), (len(p), 1)))
        return np.arange(start, start + len(p))

    def reserve(self, capacity: int) -> None:
        self.capacity = max(self.capacity, int(capacity))

    def reserve_bonds(self, capacity: int) -> None:
        self.bond_capacity = max(self.bond_capacity, int(capacity))

    # -- walls and domain ------------------------------------------------------------------
    def add_wall(self, name: str, vertices, faces=None, material: str = None) -> int:
        if any(w.name == name for w in self.walls):
            raise DemcalError(f"wall {name!r} is defined twice; give each wall a unique name", field="wall.name")
        if material is None:
            raise DemcalError("give the wall material name", field=f"wall[{name}].material")
        self._mat(material, f"wall[{name}].material")
        wall = vertices if isinstance(vertices, WallMesh) and faces is None else as_wall_mesh(name, vertices, faces,
                                                                                           material)
        if wall.name != name or wall.material != material:
            wall = WallMesh(name, wall.vertices, wall.faces, material)
        self.walls.append(wall)
        return len(self.walls) - 1

    def set_domain(self, lower, upper) -> None:
        lo, hi = np.asarray(lower, dtype=np.float64), np.asarray(upper, dtype=np.float64)
        if lo.shape != (3,) or hi.shape != (3,) or np.any(hi <= lo):
            raise DemcalError("domain needs lower < upper in every axis (metres)", field="domain")
        self.domain = (lo, hi)

    # -- finalize --------------------------------------------------------------------------
    def finalize(self, device: str = "cpu") -> "Model":
        return Model(self, device)


def bond_param_row(params: BondParameters) -> np.ndarray:
    return np.array([params.normal_stiffness_per_area, params.shear_stiffness_per_area,
                     params.critical_normal_stress, params.critical_shear_stress, params.radius_scale])


def _concat(blocks: list[SphereBlock]) -> SphereBlock:
    if not blocks:
        z3 = np.zeros((0, 3))
        return SphereBlock(z3, np.zeros(0), np.zeros(0, np.int32), z3, z3, np.zeros(0, np.int32))
    return SphereBlock(*(np.concatenate([getattr(b, f) for b in blocks])
                         for f in ("positions", "radii", "material", "velocities", "angular_velocities", "body_ids")))


@dataclass(frozen=True)
class PairTable:
    """Per material pair (nmat x nmat, flattened) effective contact parameters, float32."""

    youngs: np.ndarray     # E*
    shear: np.ndarray      # G*
    damping: np.ndarray    # 2 sqrt(5/6) |beta|
    damping_tangential: np.ndarray  # 2 sqrt(5/6) |beta| sqrt(St/Sn) = ... sqrt(4 G*/E*)
    friction: np.ndarray   # mu_s
    rolling: np.ndarray    # mu_r
    defined: np.ndarray    # bool


# E*, G*, normal damping prefactor, tangential damping prefactor, mu_s, mu_r of a material pair
PAIR_PARAMETERS = wp.types.vector(length=6, dtype=wp.float32)


def pair_table(materials: list[Material], interactions: dict[tuple[int, int], Interaction]) -> PairTable:
    n = len(materials)
    E, G, D, MU, MR = (np.zeros((n, n)) for _ in range(5))
    defined = np.zeros((n, n), dtype=bool)
    for a in range(n):
        for b in range(n):
            E[a, b] = effective_youngs_modulus(materials[a], materials[b])
            G[a, b] = effective_shear_modulus(materials[a], materials[b])
            inter = interactions.get((min(a, b), max(a, b)))
            if inter is not None:
                defined[a, b] = True
                D[a, b] = damping_prefactor(inter.restitution)
                MU[a, b] = inter.static_friction
                MR[a, b] = inter.rolling_friction
    # St/Sn = 8 G* sqrt(R* d) / (2 E* sqrt(R* d)) = 4 G*/E*, so sqrt(St m*) = sqrt(4 G*/E*) sqrt(Sn m*)
    DT = D * np.sqrt(4.0 * G / E)
    return PairTable(E.ravel(), G.ravel(), D.ravel(), DT.ravel(), MU.ravel(), MR.ravel(), defined)


class Model:
    """Model parameters and per-sphere and per-bond constants on a device; ``state()`` creates a fresh
    :class:`State` (the per-step arrays)."""

    def __init__(self, builder: ModelBuilder, device: str = "cpu"):
        wp.init()
        try:
            self.device = wp.get_device(device)
        except Exception as exc:
            raise DemcalError(f"device {device!r} is not available ({exc}); use device='cpu'",
                              field="device") from exc
        self.gravity = builder.gravity
        self.materials = list(builder.materials)
        self.material_index = dict(builder.material_index)
        self.interactions = dict(builder.interactions)
        self.walls = list(builder.walls)
        self.initial = _concat(builder.blocks)
        n0 = len(self.initial.radii)
        self.capacity = max(builder.capacity, n0, 1)
        self.bond_pairs_initial = (np.concatenate(builder.bond_pairs) if builder.bond_pairs
                                   else np.zeros((0, 2), np.int32))
        self.bond_params_initial = (np.concatenate(builder.bond_param_rows) if builder.bond_param_rows
                                    else np.zeros((0, 5)))
        self.bond_capacity = max(builder.bond_capacity, len(self.bond_pairs_initial))
        self._check_interactions()
        self.pairs = pair_table(self.materials, self.interactions)
        self.n_materials = len(self.materials)
        self.topology: WallTopology = build_topology(self.walls)
        self.domain = builder.domain if builder.domain is not None else self._default_domain()
        # device copies of the parameter tables
        d = self.device
        f32 = lambda a: wp.array(np.asarray(a, dtype=np.float32), dtype=wp.float32, device=d)
        i32 = lambda a: wp.array(np.asarray(a, dtype=np.int32).reshape(-1), dtype=wp.int32, device=d)
        self.pair_youngs = f32(self.pairs.youngs)
        self.pair_shear = f32(self.pairs.shear)
        self.pair_damping = f32(self.pairs.damping)
        self.pair_damping_tangential = f32(self.pairs.damping_tangential)
        self.pair_friction = f32(self.pairs.friction)
        self.pair_rolling = f32(self.pairs.rolling)
        # the same six per material pair side by side (one load per contact in the contact kernel)
        self.pair_parameters = wp.array(np.column_stack([self.pairs.youngs, self.pairs.shear, self.pairs.damping,
                                                         self.pairs.damping_tangential, self.pairs.friction,
                                                         self.pairs.rolling]).astype(np.float32),
                                        dtype=PAIR_PARAMETERS, device=d)
        topo = self.topology
        self.n_walls = len(self.walls)
        self.wall_material = i32([self.material_index[w.material] for w in self.walls] or [0])
        self.wall_vertices = wp.array(topo.vertices.astype(np.float32) if len(topo.vertices) else
                                      np.zeros((1, 3), np.float32), dtype=wp.vec3, device=d)
        self.wall_faces = i32(topo.faces if len(topo.faces) else np.zeros((1, 3)))
        self.wall_face_wall = i32(topo.face_wall if len(topo.face_wall) else [0])
        self.wall_face_edges = i32(topo.face_edges if len(topo.face_edges) else np.zeros((1, 3)))
        self.wall_edge_start = i32(topo.edge_face_start if len(topo.edge_face_start) else [0])
        self.wall_edge_faces = i32(topo.edge_faces if len(topo.edge_faces) else [0])
        self.wall_vertex_start = i32(topo.vertex_face_start if len(topo.vertex_face_start) else [0])
        self.wall_vertex_faces = i32(topo.vertex_faces if len(topo.vertex_faces) else [0])
        self.wall_barycentric = wp.array(barycentric_gradients(topo.vertices, topo.faces), dtype=wp.vec3, device=d)
        self.wall_coplanar_start = i32(topo.coplanar_start)
        self.wall_coplanar_faces = i32(topo.coplanar_faces if len(topo.coplanar_faces) else [0])
        # one BVH mesh per wall, in the wall's own (rest) frame; faces local to the wall
        self.wall_meshes = []
        for w in range(self.n_walls):
            f0, f1 = topo.wall_face_start[w], topo.wall_face_start[w + 1]
            v0, v1 = topo.wall_vertex_start[w], topo.wall_vertex_start[w + 1]
            pts = wp.array(topo.vertices[v0:v1].astype(np.float32), dtype=wp.vec3, device=d)
            idx = wp.array((topo.faces[f0:f1] - v0).astype(np.int32).reshape(-1), dtype=wp.int32, device=d)
            self.wall_meshes.append(wp.Mesh(points=pts, indices=idx))
        self.wall_mesh_ids = wp.array(np.array([m.id for m in self.wall_meshes] or [0], dtype=np.uint64),
                                      dtype=wp.uint64, device=d)
        self.wall_face_offset = i32(topo.wall_face_start)
        # per-sphere and per-bond constants (warp.sim keeps them in its Model too)
        cap, bcap = self.capacity, max(self.bond_capacity, 1)
        zf = lambda n: wp.zeros(n, dtype=wp.float32, device=d)  # noqa: E731
        self.radius, self.mass, self.inv_mass, self.inv_inertia = zf(cap), zf(cap), zf(cap), zf(cap)
        self.material = wp.zeros(cap, dtype=wp.int32, device=d)
        self.body = wp.full(cap, -1, dtype=wp.int32, device=d)
        self.bond_pairs = wp.zeros(bcap, dtype=wp.vec2i, device=d)
        (self.bond_normal_stiffness, self.bond_shear_stiffness, self.bond_critical_normal_stress,
         self.bond_critical_shear_stress, self.bond_radius, self.bond_length) = (zf(bcap) for _ in range(6))
        if n0:
            self.write_sphere_constants(0, self.initial)
        if len(self.bond_pairs_initial):
            self.write_bond_constants(0, self.bond_pairs_initial, self.bond_params_initial, self.initial.positions)

    # per-sphere constants: the names of the capacity-long arrays (checkpoints)
    SPHERE_CONSTANTS = ("radius", "mass", "inv_mass", "inv_inertia", "material", "body")
    BOND_CONSTANTS = ("bond_pairs", "bond_normal_stiffness", "bond_shear_stiffness", "bond_critical_normal_stress",
                      "bond_critical_shear_stress", "bond_radius", "bond_length")

    def write_sphere_constants(self, start: int, blk: SphereBlock) -> None:
        """Radius, mass, inertia, material and body of a block of spheres in slots start..
        (numpy round trip; insertion is rare)."""
        sl = slice(start, start + len(blk.radii))
        dens = np.array([m.density for m in self.materials])[blk.material]
        # solid sphere: m = 4/3 pi r^3 rho, I = 2/5 m r^2
        mass = 4.0 / 3.0 * math.pi * blk.radii ** 3 * dens
        inertia = 0.4 * mass * blk.radii ** 2
        _put(self.radius, sl, blk.radii)
        _put(self.mass, sl, mass)
        _put(self.inv_mass, sl, 1.0 / mass)
        _put(self.inv_inertia, sl, 1.0 / inertia)
        _put(self.material, sl, blk.material, np.int32)
        _put(self.body, sl, blk.body_ids, np.int32)

    def write_bond_constants(self, start: int, pairs: np.ndarray, params: np.ndarray, positions: np.ndarray) -> None:
        """Pairs and parameters (rows of bond_param_row) of bonds in slots start..; the bond length
        and radius from the spheres' positions (all spheres, by slot) and radii."""
        sl = slice(start, start + len(pairs))
        pos = np.asarray(positions, dtype=np.float64)
        rad = self.radius.numpy().astype(np.float64)
        i, j = pairs[:, 0], pairs[:, 1]
        _put(self.bond_pairs, sl, pairs, np.int32)
        _put(self.bond_normal_stiffness, sl, params[:, 0])
        _put(self.bond_shear_stiffness, sl, params[:, 1])
        _put(self.bond_critical_normal_stress, sl, params[:, 2])
        _put(self.bond_critical_shear_stress, sl, params[:, 3])
        _put(self.bond_radius, sl, np.minimum(rad[i], rad[j]) * params[:, 4])
        _put(self.bond_length, sl, np.linalg.norm(pos[i] - pos[j], axis=1))

    def _check_interactions(self) -> None:
        used = set(int(m) for m in np.unique(self.initial.material))
        wall_mats = {self.material_index[w.material] for w in self.walls}
        # every material not used only by walls may belong to spheres (now or inserted later)
        sphere_mats = set(range(len(self.materials))) - (wall_mats - used)
        for a in sphere_mats:
            for b in sphere_mats | wall_mats:
                if (min(a, b), max(a, b)) not in self.interactions:
                    na, nb = self.materials[a].name, self.materials[b].name
                    raise DemcalError(f"no interaction for the pair ({na!r}, {nb!r}); call "
                                      f"set_interaction({na!r}, {nb!r}, Interaction(...))",
                                      field="interaction")

    def _default_domain(self) -> tuple[np.ndarray, np.ndarray]:
        pts = [self.initial.positions] + [w.vertices for w in self.walls]
        pts = np.concatenate([p for p in pts if len(p)]) if any(len(p) for p in pts) else np.zeros((1, 3))
        rmax = float(self.initial.radii.max()) if len(self.initial.radii) else 0.0
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        margin = 0.25 * float(np.max(hi - lo)) + 4.0 * rmax + 1e-3
        return lo - margin, hi + margin

    def wall_index(self, name: str) -> int:
        for i, w in enumerate(self.walls):
            if w.name == name:
                return i
        raise DemcalError(f"no wall named {name!r} (walls: {[w.name for w in self.walls]})", field="wall.name")

    def state(self) -> "State":
        return State.from_model(self)


def _put(arr, sl: slice, values, dtype=np.float32) -> None:
    a = arr.numpy()
    a[sl] = np.asarray(values).astype(dtype)
    arr.assign(a)


def bond_normals(positions: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Unit normals i -> j of bonds (pairs of indices into positions), float32 (0 where the centres coincide)."""
    d = (positions[pairs[:, 1]] - positions[pairs[:, 0]]).astype(np.float64)
    dist = np.linalg.norm(d, axis=1)
    return np.divide(d, dist[:, None], out=np.zeros_like(d), where=dist[:, None] > 0).astype(np.float32)


@dataclass
class State:
    """Per-step arrays on the model's device (see the module docstring for names and dtypes)."""

    position: wp.array
    velocity: wp.array
    angular_velocity: wp.array
    force: wp.array
    torque: wp.array
    active: wp.array
    bond_active: wp.array
    bond_normal: wp.array
    bond_normal_force_s: wp.array
    bond_shear_force: wp.array
    bond_twist_moment_s: wp.array
    bond_bend_moment: wp.array
    position64: wp.array = None
    velocity64: wp.array = None
    angular_velocity64: wp.array = None
    kinematics64: bool = False  # float64 kinematics carried (models with bonds)
    n_used: int = 0
    n_bonds_used: int = 0
    extra: dict = field(default_factory=dict)

    @classmethod
    def from_model(cls, model: Model) -> "State":
        d, cap, bcap = model.device, model.capacity, max(model.bond_capacity, 1)
        z3 = lambda n: wp.zeros(n, dtype=wp.vec3, device=d)  # noqa: E731
        z1 = lambda n: wp.zeros(n, dtype=wp.float32, device=d)  # noqa: E731
        st = cls(position=z3(cap), velocity=z3(cap), angular_velocity=z3(cap), force=z3(cap), torque=z3(cap),
                 active=wp.zeros(cap, dtype=wp.int32, device=d), bond_active=wp.zeros(bcap, dtype=wp.int32, device=d),
                 bond_normal=z3(bcap), bond_normal_force_s=z1(bcap), bond_shear_force=z3(bcap),
                 bond_twist_moment_s=z1(bcap), bond_bend_moment=z3(bcap))
        # float64 kinematics for bonded models (see the module docstring); a dummy slot otherwise
        st.kinematics64 = model.bond_capacity > 0
        cap64 = cap if st.kinematics64 else 1
        st.position64, st.velocity64, st.angular_velocity64 = (wp.zeros(cap64, dtype=wp.vec3d, device=d)
                                                               for _ in range(3))
        blk = model.initial
        if len(blk.radii):
            st.write_spheres(model, 0, blk)
        if len(model.bond_pairs_initial):
            st.write_bonds(model, 0, model.bond_pairs_initial, model.bond_params_initial)
        return st

    def write_spheres(self, model: Model, start: int, blk: SphereBlock) -> np.ndarray:
        """Write a block of spheres into slots start..: their kinematics here, their constants in the model."""
        n = len(blk.radii)
        stop = start + n
        sl = slice(start, stop)
        _put(self.position, sl, blk.positions)
        _put(self.velocity, sl, blk.velocities)
        _put(self.angular_velocity, sl, blk.angular_velocities)
        if self.kinematics64:
            _put(self.position64, sl, blk.positions, np.float64)
            _put(self.velocity64, sl, blk.velocities, np.float64)
            _put(self.angular_velocity64, sl, blk.angular_velocities, np.float64)
        _put(self.active, sl, np.ones(n), np.int32)
        model.write_sphere_constants(start, blk)
        self.n_used = max(self.n_used, stop)
        return np.arange(start, stop)

    def write_bonds(self, model: Model, start: int, pairs: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Write bonds (global sphere pairs, rows of bond_param_row) into bond slots start..: intact and
        unloaded here, their constants in the model."""
        n = len(pairs)
        sl = slice(start, start + n)
        _put(self.bond_active, sl, np.ones(n), np.int32)
        for arr in (self.bond_shear_force, self.bond_bend_moment):
            _put(arr, sl, np.zeros((n, 3)))
        for arr in (self.bond_normal_force_s, self.bond_twist_moment_s):
            _put(arr, sl, np.zeros(n))
        pos = self.position.numpy()
        _put(self.bond_normal, sl, bond_normals(pos, pairs))
        model.write_bond_constants(start, pairs, params, pos)
        self.n_bonds_used = max(self.n_bonds_used, start + n)
        return np.arange(start, start + n)

    def _along_normal(self, scalar: wp.array) -> wp.array:
        # a signed magnitude along bond_normal as vectors, the float32 products the bond kernel applies
        vec = self.bond_normal.numpy() * scalar.numpy()[:, None]
        return wp.array(vec.astype(np.float32), dtype=wp.vec3, device=self.bond_normal.device)

    @property
    def bond_normal_force(self) -> wp.array:
        """The accumulated normal force on i of each bond slot as vectors, N (a copy)."""
        return self._along_normal(self.bond_normal_force_s)

    @property
    def bond_twist_moment(self) -> wp.array:
        """The accumulated twisting moment on i of each bond slot as vectors, N m (a copy)."""
        return self._along_normal(self.bond_twist_moment_s)

    def array_names(self) -> list[str]:
        return [k for k, v in self.__dict__.items() if isinstance(v, wp.array)]
