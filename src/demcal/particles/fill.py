"""Filling a closed surface mesh (a leaf scan) with equal spheres on a lattice.

The lattice is laid out in vertical columns (along the mesh's z axis). For every
column a vertical ray is cast through the mesh and the stretches of material it
crosses are found from the entry/exit faces. A stretch thinner than one sphere
diameter (a leaf blade) gets ONE sphere at its middle -- the leaf's mid-surface;
a thicker stretch gets the lattice's spheres whose centres lie inside it.

Lattices: "hexagonal" (hexagonal close packing: triangular layers stacked ABAB;
thin sheets get one triangular layer, spacing 2r) and "square" (simple cubic,
spacing 2r). Both have the first lattice point one radius inside the lower corner
of the mesh's bounding box unless ``lattice_origin`` is given.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import trimesh

from demcal.errors import DemcalError, check_input_file, one_line, warn
from demcal.particles.template import (
    PAPER_CONTACT_RADIUS_FACTOR,
    TEA_DENSITY,
    Template,
    _unit_scale,
    connected_components,
    find_bonds,
)

LATTICES = ("hexagonal", "square")
# Lattice columns (rays cast through the mesh) a fill may use: the paper's largest leaf at 0.25 mm
# needs ~1e4; 4e6 means millions of spheres and minutes of ray casting.
MAX_LATTICE_COLUMNS = 4e6
# Spheres a fill may make: the columns bound alone lets a thick mesh take ~1e2 spheres per column
# (a 30 x 12 x 1 mm slab at r = 0.01 mm: 6e7 spheres, > 13 GB before the bonds); 2e6 spheres
# (~1 GB with their bonds) is 400 times the paper's largest template.
MAX_FILL_SPHERES = 2e6
# A bonded fragment of the fill holding less than this share of its spheres is a stray: a lone sphere
# in a serration of the leaf margin narrower than the lattice spacing. Unbonded, it would enter the
# simulation as a free grain, so the fill drops it (and says so).
STRAY_FRAGMENT_SHARE = 0.01
# Longest extent (mm) of a tea-shoot component: Table 1's means are 19.6-45.2 mm. A scan read in the
# wrong unit is 10x off (cm taken for mm: a 30 mm leaf comes out 3 mm long, as a handful of spheres).
PLAUSIBLE_LEAF_LENGTH_MM = (5.0, 200.0)


def load_mesh(path: str | Path, mesh_unit: str = "mm") -> trimesh.Trimesh:
    """Read an STL/OBJ/PLY surface mesh and convert it to metres (scans are usually in mm)."""
    path = check_input_file(path, field="mesh_path", what="mesh file (STL, OBJ, PLY)")
    suffix = path.suffix.lower()
    if suffix not in (".stl", ".obj", ".ply", ".off", ".glb", ".gltf"):
        raise DemcalError(f"'{path.name}' is not a mesh file; use STL, OBJ or PLY", field="mesh_path")
    if suffix == ".stl":
        _check_stl(path)
    try:
        loaded = trimesh.load(path, force="mesh", process=False)  # processing would drop NaN vertices
    except Exception as exc:  # noqa: BLE001 - unreadable file is a user error
        # the loader's own words only when they are about the file (not e.g. a missing optional module)
        reason = "" if isinstance(exc, ImportError) else f": {one_line(exc)[:200]}"
        raise DemcalError(f"cannot read '{path}' as a {suffix[1:].upper()} mesh (damaged, or not a mesh{reason}); "
                          "export the scan again as STL, OBJ or PLY", field="mesh_path") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise DemcalError(f"'{path}' holds no triangles (empty mesh); export the scan's surface",
                          field="mesh_path")
    if not np.all(np.isfinite(loaded.vertices)):
        bad = int((~np.isfinite(loaded.vertices).all(axis=1)).sum())
        raise DemcalError(f"'{path}' has {bad} vertices with non-finite coordinates (NaN or inf); export the scan "
                          "again", field="mesh_path")
    mesh = loaded.copy()
    mesh.process()  # merge duplicate vertices, as trimesh.load(process=True) would
    mesh.apply_scale(_unit_scale(mesh_unit, "mesh_unit"))
    return mesh


def _check_leaf_size(mesh: trimesh.Trimesh, mesh_unit: str, name: str) -> None:
    """A DemcalWarning when the scan, read in ``mesh_unit``, is no size a tea leaf has (a unit mix-up)."""
    extents_mm = np.asarray(mesh.extents) * 1e3
    lo, hi = PLAUSIBLE_LEAF_LENGTH_MM
    if lo <= extents_mm.max() <= hi:
        return
    scale = _unit_scale(mesh_unit, "mesh_unit")
    fits = [u for u in ("m", "cm", "mm", "um") if lo <= extents_mm.max() * _unit_scale(u, "mesh_unit") / scale <= hi]
    hint = (f"; if the file is in {fits[0]}, pass --mesh-unit {fits[0]} "
            f"({' x '.join(f'{v:.3g}' for v in extents_mm * _unit_scale(fits[0], 'mesh_unit') / scale)} mm)"
            if fits else "")
    warn(f"read in {mesh_unit} (--mesh-unit) the mesh is {' x '.join(f'{v:.3g}' for v in extents_mm)} mm, "
         f"outside the {lo:g}-{hi:g} mm of a tea leaf (Table 1: 19.6-45.2 mm long){hint}", field=name)


def _check_stl(path: Path) -> None:
    """An STL is ASCII ('solid ... facet ... endsolid') or binary (80-byte header, uint32 count,
    50 bytes per triangle): anything else is not an STL, whatever its name."""
    size = path.stat().st_size
    with path.open("rb") as handle:
        head = handle.read(84)
        if len(head) == 84 and size == 84 + 50 * int.from_bytes(head[80:84], "little"):
            return  # a binary STL of the size its header announces
        handle.seek(0)
        text = handle.read(4096)
    try:
        sample = text.decode("ascii")
    except UnicodeDecodeError:
        sample = ""
    if sample.lstrip().lower().startswith("solid") and ("facet" in sample.lower() or size < 4096):
        return  # ASCII STL
    count = int.from_bytes(head[80:84], "little") if len(head) == 84 else 0
    raise DemcalError(f"'{path}' is not an STL: not ASCII ('solid ... facet ...') and not binary (the header "
                      f"announces {count} triangles = {84 + 50 * count} bytes, the file has {size}); "
                      "export the scan again", field="mesh_path")


def check_closed_mesh(mesh: trimesh.Trimesh, what: str = "mesh") -> trimesh.Trimesh:
    """A watertight, consistently wound, outward-facing copy of ``mesh`` or a DemcalError."""
    if mesh is None or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise DemcalError("the mesh is empty (no triangles); export the scan's closed surface", field=what)
    m = mesh.copy()
    m.merge_vertices()
    m.update_faces(m.nondegenerate_faces())
    m.remove_unreferenced_vertices()
    if len(m.faces) == 0:
        raise DemcalError("the mesh is empty (all triangles degenerate)", field=what)
    if not m.is_watertight:
        edges = m.edges_sorted
        _, counts = np.unique(edges, axis=0, return_counts=True)
        n_open = int(np.sum(counts == 1))
        raise DemcalError(
            f"the mesh is open ({n_open} boundary edges): spheres can only fill a closed solid; "
            "close the holes (e.g. 'fill holes' in Geomagic/MeshLab) and export again",
            field=what,
        )
    if not m.is_winding_consistent:
        trimesh.repair.fix_winding(m)
    m = _orient_bodies(m)
    if not m.volume > 0:
        raise DemcalError("the mesh encloses no volume; export the scan as a closed solid", field=what)
    return m


def _orient_bodies(m: trimesh.Trimesh) -> trimesh.Trimesh:
    """``m`` (watertight, each body consistently wound) with every body facing outwards.

    Each outermost body (one inside no other) whose signed volume is negative is inverted, and
    with it the bodies nested inside it, which keep their sense relative to it (a cavity stays a
    cavity). Inverting the whole mesh by the sign of its total volume is not enough for a scan of
    several shells exported with mixed normals: an inverted shell counts as negative volume, the
    alignment then turns the leaf on edge, and the column fill skips that shell (or, for shells of
    equal volume, the total is ~0 and the alignment divides by it).
    """
    n_labels, labels = _body_labels(m)
    tri = m.triangles
    signed = np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])) / 6.0
    volume = np.bincount(labels, weights=signed, minlength=n_labels)
    if n_labels == 1:
        if volume[0] < 0:
            m.invert()
        return m
    lo = np.full((n_labels, 3), np.inf)
    hi = np.full((n_labels, 3), -np.inf)
    np.minimum.at(lo, labels, tri.min(axis=1))
    np.maximum.at(hi, labels, tri.max(axis=1))
    # container[i]: the outermost body holding body i (i itself when i is outermost)
    container = np.arange(n_labels)
    holders: list[list[int]] = [[] for _ in range(n_labels)]
    point = {k: tri[np.argmax(labels == k), 0] for k in range(n_labels)}
    for j in range(n_labels):
        inner = [i for i in range(n_labels) if i != j and np.all(lo[i] >= lo[j]) and np.all(hi[i] <= hi[j])]
        if not inner:
            continue
        body = trimesh.Trimesh(m.vertices, m.faces[labels == j], process=False)
        inside = body.contains(np.array([point[i] for i in inner]))
        for i, yes in zip(inner, inside):
            if yes:
                holders[i].append(j)
    for i in range(n_labels):
        outer = [j for j in holders[i] if not holders[j]]
        if outer:
            container[i] = outer[0]
    flip = (volume[container] < 0) & np.array([not holders[c] for c in container])
    if np.any(flip):
        faces = m.faces.copy()
        faces[flip[labels]] = faces[flip[labels]][:, ::-1]
        m = trimesh.Trimesh(m.vertices, faces, process=False)
    return m


def _body_labels(m: trimesh.Trimesh) -> tuple[int, np.ndarray]:
    """Number of connected bodies (by shared edges) and each face's body label."""
    labels = trimesh.graph.connected_component_labels(m.face_adjacency, node_count=len(m.faces))
    return int(labels.max()) + 1 if len(labels) else 0, labels


def lattice_columns(lower: np.ndarray, upper: np.ndarray, radius: float, origin: np.ndarray,
                    lattice: str) -> tuple[np.ndarray, np.ndarray]:
    """Column positions (k, 2) in xy covering [lower, upper] and their layer type (0 = A, 1 = B)."""
    d = 2.0 * radius
    n_columns = (2 if lattice == "hexagonal" else 1) * float(np.prod((np.asarray(upper[:2]) - lower[:2]) / d + 4))
    if not n_columns <= MAX_LATTICE_COLUMNS:
        size = np.round((np.asarray(upper[:2]) - lower[:2]) * 1e3, 3).tolist()
        raise DemcalError(f"spheres of radius {radius * 1e3:g} mm over {size} mm need {n_columns:.3g} lattice columns "
                          f"(at most {MAX_LATTICE_COLUMNS:.0e}): the template would hold millions of spheres; use a "
                          "larger radius (the paper: 0.25 mm) or check the mesh unit", field="sphere_radius")
    if lattice == "square":
        ix = np.arange(np.floor((lower[0] - origin[0]) / d) - 1, np.ceil((upper[0] - origin[0]) / d) + 2)
        iy = np.arange(np.floor((lower[1] - origin[1]) / d) - 1, np.ceil((upper[1] - origin[1]) / d) + 2)
        gx, gy = np.meshgrid(origin[0] + ix * d, origin[1] + iy * d, indexing="ij")
        xy = np.column_stack([gx.ravel(), gy.ravel()])
        kind = np.zeros(len(xy), dtype=np.int64)
    else:
        # hexagonal close packing: triangular layer A; layer B over the triangle centres
        dy = d * np.sqrt(3.0) / 2.0
        parts, kinds = [], []
        for k, off in enumerate((np.zeros(2), np.array([d / 2.0, d / (2.0 * np.sqrt(3.0))]))):
            o = origin[:2] + off
            jy = np.arange(np.floor((lower[1] - o[1]) / dy) - 1, np.ceil((upper[1] - o[1]) / dy) + 2)
            ix = np.arange(np.floor((lower[0] - o[0]) / d) - 2, np.ceil((upper[0] - o[0]) / d) + 2)
            gi, gj = np.meshgrid(ix, jy, indexing="ij")
            x = o[0] + (gi + 0.5 * np.mod(gj, 2)) * d
            y = o[1] + gj * dy
            xy = np.column_stack([x.ravel(), y.ravel()])
            parts.append(xy)
            kinds.append(np.full(len(xy), k, dtype=np.int64))
        xy = np.vstack(parts)
        kind = np.concatenate(kinds)
    inside = ((xy[:, 0] >= lower[0]) & (xy[:, 0] <= upper[0]) & (xy[:, 1] >= lower[1]) & (xy[:, 1] <= upper[1]))
    return xy[inside], kind[inside]


def layer_spacing(radius: float, lattice: str) -> float:
    """Vertical distance between lattice layers: 2r (cubic) or 2r sqrt(2/3) (close packed)."""
    return 2.0 * radius * (np.sqrt(2.0 / 3.0) if lattice == "hexagonal" else 1.0)


def column_intervals(mesh: trimesh.Trimesh, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Stretches of material along vertical rays at ``xy``: (column index, z_in, z_out) arrays.

    Entry faces (normal pointing down) raise the winding number, exit faces lower it;
    duplicate hits where a ray passes through a shared edge or vertex are merged.
    """
    if len(xy) == 0:
        empty = np.zeros(0)
        return empty.astype(np.int64), empty, empty
    z0 = mesh.bounds[0, 2] - 1.0 * max(mesh.extents.max(), 1e-9)
    origins = np.column_stack([xy, np.full(len(xy), z0)])
    dirs = np.tile([0.0, 0.0, 1.0], (len(xy), 1))
    locs, ray_idx, tri_idx = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    nz = mesh.face_normals[tri_idx, 2]
    keep = np.abs(nz) > 1e-12
    locs, ray_idx, sign = locs[keep], ray_idx[keep], np.where(nz[keep] < 0, 1, -1)
    tol = 1e-9 * max(float(mesh.extents.max()), 1e-12)
    cols, zin, zout = [], [], []
    order = np.lexsort((locs[:, 2], ray_idx))
    ray_idx, zs, sign = ray_idx[order], locs[order, 2], sign[order]
    bounds = np.flatnonzero(np.diff(ray_idx)) + 1
    for seg in np.split(np.arange(len(ray_idx)), bounds):
        if len(seg) == 0:
            continue
        z, s = zs[seg], sign[seg]
        # merge duplicates (same z and same direction) from shared edges / vertices
        uniq_z, uniq_s = [z[0]], [s[0]]
        for zz, ss in zip(z[1:], s[1:]):
            if abs(zz - uniq_z[-1]) <= tol and ss == uniq_s[-1]:
                continue
            uniq_z.append(zz)
            uniq_s.append(ss)
        wind, start, ivs, ok = 0, 0.0, [], True
        for zz, ss in zip(uniq_z, uniq_s):
            if wind == 0 and ss == 1:
                start = zz
            wind += ss
            if wind < 0:
                ok = False
                break
            if wind == 0 and ss == -1:
                ivs.append((start, zz))
        if not ok or wind != 0:
            continue  # a ray grazing a silhouette edge: ambiguous, skip this column
        for a, b in ivs:
            cols.append(ray_idx[seg[0]])
            zin.append(a)
            zout.append(b)
    return np.asarray(cols, dtype=np.int64), np.asarray(zin), np.asarray(zout)


def fill_mesh_centres(
    mesh: trimesh.Trimesh,
    sphere_radius: float,
    *,
    lattice: str = "hexagonal",
    lattice_origin: np.ndarray | None = None,
) -> np.ndarray:
    """Sphere centres (n, 3), m, filling a closed mesh (already in metres) on a lattice."""
    if not np.isfinite(sphere_radius) or sphere_radius <= 0:
        raise DemcalError(f"must be a finite number > 0, got {sphere_radius}; set a positive radius in m", field="sphere_radius")
    if lattice not in LATTICES:
        raise DemcalError(f"unknown lattice '{lattice}'; use one of {LATTICES}", field="lattice")
    m = check_closed_mesh(mesh)
    lower, upper = m.bounds
    r = float(sphere_radius)
    origin = lower + r if lattice_origin is None else np.asarray(lattice_origin, dtype=np.float64)
    xy, kind = lattice_columns(lower, upper, r, origin, lattice)
    # volume per lattice sphere: 4 sqrt(2) r^3 (close packed), 8 r^3 (cubic)
    n_estimate = m.volume / ((4.0 * np.sqrt(2.0) if lattice == "hexagonal" else 8.0) * r**3)
    if not n_estimate <= MAX_FILL_SPHERES:
        size = np.round(m.extents * 1e3, 3).tolist()
        raise DemcalError(f"spheres of radius {r * 1e3:g} mm would fill the {size} mm mesh with about "
                          f"{n_estimate:.3g} spheres (at most {MAX_FILL_SPHERES:.0e}): use a larger radius "
                          "(the paper: 0.25 mm) or check the mesh unit", field="sphere_radius")
    cols, zin, zout = column_intervals(m, xy)
    hz = layer_spacing(r, lattice)
    period = 2 if lattice == "hexagonal" else 1
    out = []
    for c, a, b in zip(cols, zin, zout):
        k = kind[c]
        if b - a < 2.0 * r:
            # thinner than one sphere diameter: one sphere on the mid-surface (A columns only,
            # so a sheet gets one triangular layer of touching spheres)
            if k == 0:
                out.append((xy[c, 0], xy[c, 1], 0.5 * (a + b)))
            continue
        # thick: lattice levels of this column's layer type with centre inside [a, b]
        step = period * hz
        first = origin[2] + k * hz
        m0 = np.ceil((a - first) / step)
        m1 = np.floor((b - first) / step)
        for mm in np.arange(m0, m1 + 1):
            z = first + mm * step
            if a < z < b:
                out.append((xy[c, 0], xy[c, 1], z))
    if not out:
        ext = np.round(m.extents * 1e3, 3)
        raise DemcalError(
            f"the mesh (extents {ext.tolist()} mm) is too small for one sphere of radius "
            f"{r * 1e3:g} mm; use a smaller sphere_radius or check the mesh unit (mesh_unit)",
            field="sphere_radius",
        )
    return np.asarray(out, dtype=np.float64)


def fill_mesh(
    mesh: trimesh.Trimesh | str | Path,
    sphere_radius: float,
    *,
    name: str | None = None,
    mesh_unit: str = "mm",
    lattice: str = "hexagonal",
    lattice_origin: np.ndarray | None = None,
    align: bool = True,
    density: float = TEA_DENSITY,
    contact_radius: float | None = None,
    contact_radius_factor: float | None = None,
    recentre: bool = True,
    drop_strays: bool = True,
) -> Template:
    """A bonded Template filling a closed surface mesh (a scan) with equal spheres.

    mesh: a trimesh in metres, or a path to STL/OBJ/PLY in ``mesh_unit`` (default mm).
    align: first centre the mesh and rotate it to its principal axes (longest along x, thinnest
        along z), so that a leaf scanned in any pose is filled across its thickness (default; the
        ``demcal particles fill`` default too). ``align=False`` fills the mesh in its own frame:
        for a mesh already lying flat in xy whose lattice must line up with ``lattice_origin``
        (the shipped STLs against the parametric builder). ``lattice_origin`` is a point of the
        frame the lattice is laid out in, i.e. of the aligned mesh when ``align`` is on.
    contact_radius (m) or contact_radius_factor (x physical radius; default 1.2, the paper's
        0.3 mm / 0.25 mm): spheres whose contact spheres overlap are bonded.
    recentre: shift the body frame origin to the centre of mass.
    drop_strays: drop bonded fragments holding < 1 % of the spheres (STRAY_FRAGMENT_SHARE), with a
        warning; larger separate bodies are kept (a mesh of two shells is the user's to fix).
    """
    if isinstance(mesh, (str, Path)):
        name = name or Path(mesh).stem
        mesh = load_mesh(mesh, mesh_unit)
        read_in = mesh_unit
    elif not isinstance(mesh, trimesh.Trimesh):
        raise DemcalError("mesh must be a trimesh.Trimesh or a path to an STL/OBJ/PLY file", field="mesh")
    else:
        read_in = None  # a trimesh is in metres already
    m = check_closed_mesh(mesh)
    if read_in is not None:
        _check_leaf_size(m, read_in, name)
    if align:
        m = align_to_principal_axes(m)
    centres = fill_mesh_centres(m, sphere_radius, lattice=lattice, lattice_origin=lattice_origin)
    radii = np.full(len(centres), float(sphere_radius))
    if contact_radius is None and contact_radius_factor is None:
        contact_radius_factor = PAPER_CONTACT_RADIUS_FACTOR
    bonds = find_bonds(centres, radii, contact_radius, contact_radius_factor)
    if drop_strays:
        centres, bonds = drop_stray_fragments(centres, bonds, sphere_radius, name or "mesh")
        radii = np.full(len(centres), float(sphere_radius))
    rc = contact_radius if contact_radius is not None else float(sphere_radius * contact_radius_factor)
    if not rc > sphere_radius:
        # lattice neighbours touch at 2r: contact spheres of radius rc overlap only if rc > r
        field = "contact_radius" if contact_radius is not None else "contact_radius_factor"
        raise DemcalError(f"a contact radius of {rc / sphere_radius:g} x the sphere radius bonds no two spheres "
                          "(lattice neighbours touch at 2r, so their contact spheres overlap only for a contact "
                          "radius > r): the template would fall apart into single spheres; use more than 1 x r "
                          "(the paper: 1.2, 0.3 mm for 0.25 mm spheres)", field=field)
    if recentre:
        centres = centres - centres.mean(axis=0)
    return Template(name=name or "mesh", centres=centres, radii=radii, bonds=bonds, density=density,
                    contact_radius=rc, description=f"filled from a mesh, {lattice} lattice")


def drop_stray_fragments(centres: np.ndarray, bonds: np.ndarray, sphere_radius: float,
                         name: str) -> tuple[np.ndarray, np.ndarray]:
    """The fill without its stray fragments (bonded bodies under STRAY_FRAGMENT_SHARE of the spheres,
    never the largest body), the bonds renumbered; a DemcalWarning says how many spheres went."""
    labels = connected_components(len(centres), bonds)
    sizes = np.bincount(labels)
    kept_bodies = (sizes >= STRAY_FRAGMENT_SHARE * len(centres)) | (sizes == sizes.max())
    keep = kept_bodies[labels]
    n_dropped = int((~keep).sum())
    if n_dropped == 0:
        return centres, bonds
    new_index = np.cumsum(keep) - 1
    bonds = new_index[bonds[keep[bonds[:, 0]]]] if len(bonds) else bonds
    warn(f"dropped {n_dropped} stray sphere(s) in {int((~kept_bodies).sum())} fragment(s) not bonded to the "
         f"leaf ({100.0 * n_dropped / len(centres):.2g} % of the spheres): features narrower than the lattice "
         f"spacing ({2e3 * sphere_radius:g} mm), e.g. serrations of the margin; a smaller sphere radius keeps them",
         field=name)
    return centres[keep], bonds


# principal moments closer than this (relative to the largest) count as equal: the body is symmetric
# there (a ball, a cube, a round disc) and any axes in that plane are principal
EQUAL_MOMENTS_RTOL = 1e-4


def principal_axes(inertia: np.ndarray, rtol: float = EQUAL_MOMENTS_RTOL) -> np.ndarray:
    """Rotation R (rows = new x, y, z in the old frame) onto the principal axes of inertia, smallest
    moment first (x = longest extent, z = thinnest), right-handed.

    The eigenvectors are made unique: where moments are equal (a symmetric body) the axes of that
    eigenspace closest to the mesh's own axes are kept, so a ball or cube is not turned by rounding
    noise; each axis points the way its largest component is positive.
    """
    values, vectors = np.linalg.eigh(inertia)  # ascending moments, eigenvectors as columns
    scale = max(float(np.max(np.abs(values))), np.finfo(float).tiny)
    axes = []
    start = 0
    while start < 3:
        stop = start + 1
        while stop < 3 and values[stop] - values[start] <= rtol * scale:
            stop += 1
        group = vectors[:, start:stop]
        if stop - start > 1:
            # the orthonormal basis of this eigenspace nearest to the old axes it best contains
            # (polar factor of the projected axes)
            projected = group @ group.T
            keep = np.sort(np.argsort(-np.linalg.norm(projected, axis=0))[: stop - start])
            u, _, vt = np.linalg.svd(projected[:, keep], full_matrices=False)
            group = u @ vt
        axes.extend(group.T)
        start = stop
    R = np.array(axes)
    for row in R:
        if row[np.argmax(np.abs(row))] < 0:
            row *= -1
    if np.linalg.det(R) < 0:
        R[2] *= -1
    return R


def align_to_principal_axes(mesh: trimesh.Trimesh) -> trimesh.Trimesh:
    """Copy centred on its centre of mass and rotated so its principal axes of inertia are x (longest),
    y, z (thinnest): a scan lying in any pose comes out flat in xy, as the column fill expects."""
    m = mesh.copy()
    m.apply_translation(-m.center_mass)
    T = np.eye(4)
    T[:3, :3] = principal_axes(m.moment_inertia)
    m.apply_transform(T)
    return m
