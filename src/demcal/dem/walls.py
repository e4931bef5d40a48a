"""Triangle-mesh walls: geometry, topology, built-in shapes and sphere-triangle contact geometry.

A wall is a rigid triangle mesh with one material. It may translate with a prescribed,
piecewise-constant velocity (``Simulation.set_wall_velocity``): the mesh itself never
moves; contact queries are made at ``p - offset(t)`` in the mesh's own frame, so no BVH
refit is needed.

Sphere-triangle contact: the closest point of each nearby triangle is classified as a
face, edge or vertex point. A contact on a face always counts. A contact on an edge or a
vertex (a feature shared by several triangles) counts once, and only if no triangle that
shares the feature has a closer contact (or an equally close face contact): a sphere
lying on the shared edge of two coplanar triangles, or near a vertex of a fan, is pushed
exactly as by one face, never twice. Face contacts on two edge-neighbouring, nearly coplanar
facets (inside a finely faceted cylinder the centre can project into both) count once, the deeper.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import warp as wp

from demcal.errors import DemcalError

# forward kernels only: no adjoint code to compile
wp.set_module_options({"enable_backward": False})

# feature codes of the closest point on a triangle (a, b, c)
FEATURE_FACE = 0
FEATURE_VERTEX_A, FEATURE_VERTEX_B, FEATURE_VERTEX_C = 1, 2, 3
FEATURE_EDGE_AB, FEATURE_EDGE_BC, FEATURE_EDGE_CA = 4, 5, 6


@dataclass(frozen=True)
class WallMesh:
    """A named rigid triangle mesh (vertices (V,3) m, faces (F,3) int) with a material name."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    material: str = ""  # "" until ModelBuilder.add_wall names it

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def face_normals(self) -> np.ndarray:
        """Unit normal of each face (right-hand rule over its vertex order)."""
        v = self.vertices[self.faces]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def as_wall_mesh(name: str, vertices, faces, material: str) -> WallMesh:
    """Validate vertices/faces (or take them from a trimesh.Trimesh) and return a WallMesh."""
    if faces is None and hasattr(vertices, "vertices") and hasattr(vertices, "faces"):
        vertices, faces = vertices.vertices, vertices.faces
    v = np.ascontiguousarray(np.asarray(vertices, dtype=np.float64))
    f = np.ascontiguousarray(np.asarray(faces, dtype=np.int64))
    if v.ndim != 2 or v.shape[1] != 3 or v.shape[0] < 3:
        raise DemcalError(f"vertices must have shape (V>=3, 3), got {v.shape}; pass mesh vertices in metres",
                          field=f"wall[{name}].vertices")
    if f.ndim != 2 or f.shape[1] != 3 or f.shape[0] < 1:
        raise DemcalError(f"faces must have shape (F, 3), got {f.shape}; pass triangle vertex indices",
                          field=f"wall[{name}].faces")
    if f.min() < 0 or f.max() >= v.shape[0]:
        raise DemcalError("a face refers to a vertex that does not exist; check the mesh indices",
                          field=f"wall[{name}].faces")
    if not np.all(np.isfinite(v)):
        raise DemcalError("vertices contain NaN or inf; repair the mesh", field=f"wall[{name}].vertices")
    area = 0.5 * np.linalg.norm(np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]]), axis=1)
    keep = area > 1e-14 * max(1.0, float(np.ptp(v, axis=0).max()) ** 2)
    if not np.any(keep):
        raise DemcalError("all triangles are degenerate (zero area); check the mesh", field=f"wall[{name}].faces")
    return WallMesh(name, v, f[keep], material)


def load_wall_mesh(name: str, path: str | Path, material: str, scale: float = 1.0) -> WallMesh:
    """Load an STL/OBJ/PLY file with trimesh; ``scale`` converts its units to metres (0.001 for mm)."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise DemcalError(f"file {str(path)!r} does not exist; give the path of an STL/OBJ/PLY mesh",
                          field=f"wall[{name}].path")
    try:
        mesh = trimesh.load(str(path), force="mesh")
    except Exception as exc:  # trimesh raises many types
        raise DemcalError(f"cannot read {str(path)!r} as a triangle mesh ({exc}); export it as STL or OBJ",
                          field=f"wall[{name}].path") from exc
    return as_wall_mesh(name, np.asarray(mesh.vertices) * scale, np.asarray(mesh.faces), material)


def plate_mesh(name: str, lower_xy, upper_xy, z: float, material: str, divisions: int = 1) -> WallMesh:
    """A flat rectangular plate at height z, normal +z, split into 2*divisions^2 triangles."""
    n = int(divisions)
    xs = np.linspace(lower_xy[0], upper_xy[0], n + 1)
    ys = np.linspace(lower_xy[1], upper_xy[1], n + 1)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    verts = np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, float(z))])
    faces = []
    for i in range(n):
        for j in range(n):
            a, b, c, d = i * (n + 1) + j, (i + 1) * (n + 1) + j, (i + 1) * (n + 1) + j + 1, i * (n + 1) + j + 1
            faces += [(a, b, c), (a, c, d)]
    return as_wall_mesh(name, verts, np.array(faces), material)


def square_plate_mesh(size: float, z: float = 0.0, divisions: int = 4, name: str = "plate",
                      material: str = "") -> WallMesh:
    """Square plate of side ``size`` centred on the z axis at height z, normals +z."""
    return plate_mesh(name, (-size / 2, -size / 2), (size / 2, size / 2), z, material, divisions)


def _ring_faces(segments: int, rings: int, inward: bool) -> np.ndarray:
    """Two triangles per quad between consecutive rings of ``segments`` vertices (closed round)."""
    faces = []
    for r in range(rings):
        lo, hi = r * segments, (r + 1) * segments
        for i in range(segments):
            j = (i + 1) % segments  # closes the ring
            if inward:  # counter-clockwise seen from the axis -> normals towards the axis
                faces += [(lo + i, hi + i, lo + j), (lo + j, hi + i, hi + j)]
            else:
                faces += [(lo + i, lo + j, hi + j), (lo + i, hi + j, hi + i)]
    return np.asarray(faces, dtype=np.int64)


def cylinder_shell_mesh(name: str, radius: float, height: float, material: str, centre_xy=(0.0, 0.0),
                        z_bottom: float = 0.0, segments: int = 64, rings: int = 1) -> WallMesh:
    """An open cylindrical shell (no lids) with its vertices on ``radius``, axis +z."""
    if radius <= 0 or height <= 0:
        raise DemcalError("cylinder radius and height must be > 0; give them in metres",
                          field=f"wall[{name}].radius")
    seg, rg = int(segments), int(rings)
    ang = np.linspace(0.0, 2.0 * np.pi, seg, endpoint=False)
    zs = np.linspace(z_bottom, z_bottom + height, rg + 1)
    verts = np.array([(centre_xy[0] + radius * np.cos(a), centre_xy[1] + radius * np.sin(a), z)
                      for z in zs for a in ang])
    return as_wall_mesh(name, verts, _ring_faces(seg, rg, inward=False), material)


def corner_excess(inner_radius: float, segments: int) -> float:
    """How far the facet corners of a polygonal tube lie outside its inner radius, m.

    # polygon with apothem a: circumradius = a / cos(pi/n)
    """
    return inner_radius * (1.0 / math.cos(math.pi / segments) - 1.0)


def auto_height_segments(inner_radius: float, height: float, segments: int, max_aspect: float = 4.0) -> int:
    """Rings along the height so facets are at most ``max_aspect`` times taller than wide."""
    facet_width = 2.0 * inner_radius * math.tan(math.pi / segments)
    return max(1, math.ceil(height / (max_aspect * facet_width)))


def cylinder_mesh(inner_radius: float, height: float, segments: int = 128, height_segments: int = 0,
                  z_bottom: float = 0.0, name: str = "cylinder", material: str = "") -> WallMesh:
    """Open polygonal tube around the z axis whose flat facets sit at ``inner_radius`` (apothem),
    so nothing inside gets closer to the axis-normal wall than the inner radius; normals inward.

    At the facet corners the wall lies ``corner_excess`` further out: 0.015 mm for 128 segments
    at R = 50 mm (6 % of a 0.25 mm sphere). Vertices are offset by half a segment so a facet
    centre lies on the +X axis; ``height_segments`` 0 chooses facets at most ~4x taller than wide.
    """
    if height_segments <= 0:
        height_segments = auto_height_segments(inner_radius, height, segments)
    circum = inner_radius / math.cos(math.pi / segments)
    angles = (np.arange(segments) + 0.5) * (2.0 * math.pi / segments)
    ring = np.stack([circum * np.cos(angles), circum * np.sin(angles)], axis=1)
    zs = z_bottom + np.linspace(0.0, height, height_segments + 1)
    vertices = np.concatenate([np.column_stack([ring, np.full(segments, z)]) for z in zs], axis=0)
    return WallMesh(name, vertices.astype(np.float64), _ring_faces(segments, height_segments, inward=True), material)


def box_mesh(name: str, lower, upper, material: str, open_top: bool = True) -> WallMesh:
    """Inside faces of an axis-aligned box (floor and four sides, a lid unless open_top)."""
    x0, y0, z0 = lower
    x1, y1, z1 = upper
    v = np.array([(x0, y0, z0), (x1, y0, z0), (x1, y1, z0), (x0, y1, z0),
                  (x0, y0, z1), (x1, y0, z1), (x1, y1, z1), (x0, y1, z1)], dtype=float)
    quads = [(0, 1, 2, 3), (0, 1, 5, 4), (1, 2, 6, 5), (2, 3, 7, 6), (3, 0, 4, 7)]
    if not open_top:
        quads.append((4, 5, 6, 7))
    faces = []
    for a, b, c, d in quads:
        faces += [(a, b, c), (a, c, d)]
    return as_wall_mesh(name, v, np.array(faces), material)


@dataclass(frozen=True)
class WallTopology:
    """Concatenated wall geometry with feature adjacency (all walls, global indices)."""

    vertices: np.ndarray        # (V,3) float
    faces: np.ndarray           # (F,3) int32 global vertex ids
    face_wall: np.ndarray       # (F,) int32 wall index
    face_edges: np.ndarray      # (F,3) int32 edge ids of ab, bc, ca
    edge_face_start: np.ndarray  # (E+1,) CSR into edge_faces
    edge_faces: np.ndarray      # faces sharing each edge
    vertex_face_start: np.ndarray  # (V+1,)
    vertex_faces: np.ndarray    # faces sharing each vertex
    wall_face_start: np.ndarray  # (W+1,) first global face of each wall
    wall_vertex_start: np.ndarray  # (W+1,)
    coplanar_start: np.ndarray  # (F+1,) CSR into coplanar_faces
    coplanar_faces: np.ndarray  # edge-neighbours of each face whose normals are within ~20 degrees


def _csr(keys: np.ndarray, values: np.ndarray, n_keys: int) -> tuple[np.ndarray, np.ndarray]:
    order = np.argsort(keys, kind="stable")
    counts = np.bincount(keys, minlength=n_keys)
    start = np.zeros(n_keys + 1, dtype=np.int32)
    start[1:] = np.cumsum(counts)
    return start, values[order].astype(np.int32)


def build_topology(walls: list[WallMesh]) -> WallTopology:
    """Merge walls into global arrays and build edge/vertex -> faces adjacency (per wall)."""
    verts, faces, face_wall = [], [], []
    wall_face_start, wall_vertex_start = [0], [0]
    v_off = 0
    for w, wall in enumerate(walls):
        # merge duplicate vertices so adjacency is found in meshes stored as triangle soup (STL)
        uniq, inverse = np.unique(np.round(wall.vertices, 12), axis=0, return_inverse=True)
        f = inverse.reshape(-1)[wall.faces]
        verts.append(uniq)
        faces.append(f + v_off)
        face_wall.append(np.full(len(f), w))
        v_off += len(uniq)
        wall_face_start.append(wall_face_start[-1] + len(f))
        wall_vertex_start.append(v_off)
    V = np.concatenate(verts) if verts else np.zeros((0, 3))
    F = np.concatenate(faces).astype(np.int64) if faces else np.zeros((0, 3), dtype=np.int64)
    FW = np.concatenate(face_wall).astype(np.int32) if face_wall else np.zeros(0, dtype=np.int32)
    nf = len(F)
    # edges: sorted vertex pairs of ab, bc, ca
    e_all = np.stack([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]], axis=1).reshape(-1, 2)
    e_all.sort(axis=1)
    if nf:
        uniq_e, e_inv = np.unique(e_all, axis=0, return_inverse=True)
        e_inv = e_inv.reshape(-1)
    else:
        uniq_e, e_inv = np.zeros((0, 2), dtype=np.int64), np.zeros(0, dtype=np.int64)
    face_edges = e_inv.reshape(nf, 3).astype(np.int32)
    face_ids3 = np.repeat(np.arange(nf), 3)
    edge_start, edge_faces = _csr(e_inv, face_ids3, len(uniq_e))
    vert_start, vert_faces = _csr(F.reshape(-1), face_ids3, len(V))
    cop_start, cop_faces = _coplanar_neighbours(V, F, face_edges, edge_start, edge_faces)
    return WallTopology(V, F.astype(np.int32), FW, face_edges, edge_start, edge_faces, vert_start, vert_faces,
                        np.array(wall_face_start, dtype=np.int32), np.array(wall_vertex_start, dtype=np.int32),
                        cop_start, cop_faces)


# two facets count as nearly coplanar when their normals are within ~20 degrees (|cos| > 0.94); flat
# neighbours (bent by < 1e-6 rad) never both hold a face contact (the interiors of coplanar triangles
# are disjoint), so they are left out of the check
COPLANAR_COSINE = 0.94
FLAT_BEND = 1e-6


def _coplanar_neighbours(V, F, face_edges, edge_start, edge_faces) -> tuple[np.ndarray, np.ndarray]:
    """For each face, its edge-neighbours that are nearly coplanar but not flat (the candidates for a
    double face contact near a shared edge, e.g. the facets of a cylinder)."""
    nf = len(F)
    if nf == 0:
        return np.zeros(1, dtype=np.int32), np.zeros(0, dtype=np.int32)
    v = V.astype(np.float64)
    nrm = np.cross(v[F[:, 1]] - v[F[:, 0]], v[F[:, 2]] - v[F[:, 0]])
    nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
    # every ordered pair of faces sharing an edge: entry k of an edge with L faces pairs with entry k + o (mod L)
    counts = np.diff(edge_start)
    edge_of = np.repeat(np.arange(len(counts)), counts)
    pos = np.arange(len(edge_faces)) - edge_start[edge_of]
    size = counts[edge_of]
    t_all, a_all = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)]
    for o in range(1, int(size.max()) if len(size) else 1):
        k = np.nonzero(size > o)[0]
        partner = edge_start[edge_of[k]] + (pos[k] + o) % size[k]
        t_all.append(edge_faces[k].astype(np.int64))
        a_all.append(edge_faces[partner].astype(np.int64))
    t, a = np.concatenate(t_all), np.concatenate(a_all)
    cos = np.abs(np.einsum("ij,ij->i", nrm[t], nrm[a]))
    # the bend angle from the cross product (accurate where the cosine is near 1)
    bend = np.linalg.norm(np.cross(nrm[t], nrm[a]), axis=1)
    keep = (t != a) & (cos > COPLANAR_COSINE) & (bend >= FLAT_BEND)
    pairs = np.unique(np.column_stack([t[keep], a[keep]]), axis=0) if np.any(keep) else np.zeros((0, 2), np.int64)
    start = np.zeros(nf + 1, dtype=np.int32)
    start[1:] = np.cumsum(np.bincount(pairs[:, 0], minlength=nf))
    return start, pairs[:, 1].astype(np.int32)


# ---------------------------------------------------------------------------------------------
# Warp functions: closest point on a triangle with feature classification
# ---------------------------------------------------------------------------------------------

@wp.func
def closest_on_segment(p: wp.vec3, a: wp.vec3, b: wp.vec3) -> wp.vec3:
    # returns (t, distance^2, unused) for the closest point a + t (b - a), t in [0, 1]
    ab = b - a
    denom = wp.dot(ab, ab)
    t = wp.clamp(wp.dot(p - a, ab) / denom, wp.float32(0.0), wp.float32(1.0))
    q = a + t * ab
    return wp.vec3(t, wp.length_sq(p - q), wp.float32(0.0))


@wp.func
def _closest_feature(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3, u: wp.float32, v: wp.float32) -> wp.vec4:
    # the classification of triangle_closest_feature, given the barycentrics u (of a), v (of b)
    tol = wp.float32(1.0e-5)
    w = wp.float32(1.0) - u - v
    if u > tol and v > tol and w > tol:
        q = u * a + v * b + w * c
        return wp.vec4(q[0], q[1], q[2], wp.float32(0.0))
    s_ab = closest_on_segment(p, a, b)
    s_bc = closest_on_segment(p, b, c)
    s_ca = closest_on_segment(p, c, a)
    t = s_ab[0]
    d2 = s_ab[1]
    e0 = a
    e1 = b
    feat = int(4)
    v0 = int(1)
    v1 = int(2)
    if s_bc[1] < d2:
        t = s_bc[0]
        d2 = s_bc[1]
        e0 = b
        e1 = c
        feat = 5
        v0 = 2
        v1 = 3
    if s_ca[1] < d2:
        t = s_ca[0]
        d2 = s_ca[1]
        e0 = c
        e1 = a
        feat = 6
        v0 = 3
        v1 = 1
    q = e0 + t * (e1 - e0)
    if t <= tol:
        q = e0
        feat = v0
    elif t >= wp.float32(1.0) - tol:
        q = e1
        feat = v1
    return wp.vec4(q[0], q[1], q[2], wp.float32(feat))


@wp.func
def triangle_closest_feature(p: wp.vec3, a: wp.vec3, b: wp.vec3, c: wp.vec3) -> wp.vec4:
    """Closest point of triangle abc to p: returns (qx, qy, qz, feature) with the FEATURE_* code.

    Face only when the projection lies strictly inside (all barycentrics > tol); otherwise the
    nearest edge, snapped to a vertex near its ends, so coplanar neighbours agree on shared features.
    """
    n = wp.cross(b - a, c - a)
    nn = wp.dot(n, n)
    # barycentric coordinates of the projection of p on the plane
    u = wp.dot(wp.cross(c - b, p - b), n) / nn
    v = wp.dot(wp.cross(a - c, p - c), n) / nn
    return _closest_feature(p, a, b, c, u, v)


@wp.func
def face_closest_feature(p: wp.vec3, t: int, verts: wp.array(dtype=wp.vec3), faces: wp.array(dtype=wp.int32),
                         bary: wp.array(dtype=wp.vec3)) -> wp.vec4:
    """triangle_closest_feature of face t with its barycentric gradients precomputed
    (``WallTopology.barycentric_gradients``): u = (p - b) . g_u, v = (p - c) . g_v."""
    a = verts[faces[3 * t]]
    b = verts[faces[3 * t + 1]]
    c = verts[faces[3 * t + 2]]
    return _closest_feature(p, a, b, c, wp.dot(p - b, bary[2 * t]), wp.dot(p - c, bary[2 * t + 1]))


def barycentric_gradients(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(2F, 3) float32: per face g_u = n x (c - b) / |n|^2 and g_v = n x (a - c) / |n|^2 (n = (b - a) x (c - a)),
    so the barycentrics of a point's projection are u = (p - b) . g_u, v = (p - c) . g_v (the scalar triple
    product of triangle_closest_feature, rearranged)."""
    if len(faces) == 0:
        return np.zeros((2, 3), dtype=np.float32)
    a, b, c = (vertices[faces[:, k]].astype(np.float64) for k in range(3))
    n = np.cross(b - a, c - a)
    nn = np.einsum("ij,ij->i", n, n)[:, None]
    g = np.empty((2 * len(faces), 3))
    g[0::2] = np.cross(n, c - b) / nn
    g[1::2] = np.cross(n, a - c) / nn
    return g.astype(np.float32)
