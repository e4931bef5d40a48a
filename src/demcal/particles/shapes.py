"""Parametric tea-leaf shapes from the seed paper's Table 1 mean sizes (for users without a scanner).

A component is a flat sheet lying in the body xy plane (the leaf's mid-surface at z = 0),
made of: a bud (narrow lanceolate outline), leaf blades (elliptic-lanceolate outline), and
a short flattened stem/petiole strip joining them. The stem runs along +x from x = 0; the
overall bounding box of the outline is fitted to the paper's mean length (x) and width (y).

The same outline gives (a) the sphere centres directly, by testing lattice points against
the outline polygons, and (b) a closed slab mesh (STL) of the leaf's thickness, which
:func:`demcal.particles.fill.fill_mesh` fills -- both must give the same spheres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from matplotlib.path import Path as MplPath

from demcal.errors import DemcalError
from demcal.particles.fill import lattice_columns
from demcal.particles.template import (
    PAPER_CONTACT_RADIUS_FACTOR,
    TEA_DENSITY,
    Template,
    find_bonds,
)

MM = 1e-3


@dataclass(frozen=True)
class Blade:
    """A leaf or bud outline: base at ``base`` (mm), axis at ``angle_deg`` from +x."""

    name: str
    base: tuple[float, float]
    angle_deg: float
    length: float  # mm
    width: float  # mm
    base_exponent: float  # a in u^a (1-u)^b: < 1 gives a rounded base
    tip_exponent: float  # b: ~1 gives an acute tip, > 1 an acuminate one

    def half_width(self, u: np.ndarray) -> np.ndarray:
        # beta-profile leaf outline: w(u) = W/2 * u^a (1-u)^b / max
        a, b = self.base_exponent, self.tip_exponent
        us = a / (a + b)
        peak = us**a * (1.0 - us) ** b
        return 0.5 * self.width * np.clip(u, 0, 1) ** a * np.clip(1.0 - u, 0, 1) ** b / peak

    def polygon(self, n: int = 160) -> np.ndarray:
        """(k, 2) outline in mm, counter-clockwise."""
        t = np.linspace(0.0, np.pi, n)
        u = 0.5 * (1.0 - np.cos(t))  # cluster points at base and tip
        s = u * self.length
        w = self.half_width(u)
        right = np.column_stack([s, -w])
        left = np.column_stack([s[::-1], w[::-1]])[1:-1]
        local = np.vstack([right, left])
        c, sn = np.cos(np.radians(self.angle_deg)), np.sin(np.radians(self.angle_deg))
        R = np.array([[c, -sn], [sn, c]])
        return local @ R.T + np.asarray(self.base)


@dataclass(frozen=True)
class Strip:
    """A stem or petiole: a straight strip from ``start`` to ``end`` (mm) of ``width`` (mm)."""

    name: str
    start: tuple[float, float]
    end: tuple[float, float]
    width: float

    def polygon(self) -> np.ndarray:
        p0, p1 = np.asarray(self.start, float), np.asarray(self.end, float)
        d = (p1 - p0) / np.linalg.norm(p1 - p0)
        nrm = np.array([-d[1], d[0]]) * self.width / 2.0
        return np.array([p0 - nrm, p1 - nrm, p1 + nrm, p0 + nrm])


@dataclass(frozen=True)
class LeafShape:
    """A tea-shoot component: named parts (outlines, mm) and the sheet thickness (mm)."""

    name: str
    parts: tuple  # Blade | Strip, in part order
    thickness_mm: float
    description: str

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(p.name for p in self.parts)

    def polygons(self) -> list[np.ndarray]:
        return [p.polygon() for p in self.parts]

    def bounds_mm(self) -> np.ndarray:
        pts = np.vstack(self.polygons())
        return np.array([pts.min(axis=0), pts.max(axis=0)])

    def part_of(self, xy_mm: np.ndarray) -> np.ndarray:
        """Index of the first part whose outline contains each point; -1 outside all parts."""
        out = np.full(len(xy_mm), -1, dtype=np.int64)
        for k, poly in enumerate(self.polygons()):
            inside = MplPath(np.vstack([poly, poly[:1]]), closed=True).contains_points(xy_mm)
            out[(out < 0) & inside] = k
        return out

    def mesh(self):
        """Closed slab mesh (trimesh, mm) of the outline union, mid-surface at z = 0."""
        import manifold3d
        import trimesh

        sections = [manifold3d.CrossSection([poly.tolist()]) for poly in self.polygons()]
        union = manifold3d.CrossSection.batch_boolean(sections, manifold3d.OpType.Add)
        solid = manifold3d.Manifold.extrude(union, self.thickness_mm).translate((0.0, 0.0, -self.thickness_mm / 2))
        mm = solid.to_mesh()
        return trimesh.Trimesh(vertices=np.asarray(mm.vert_properties)[:, :3], faces=np.asarray(mm.tri_verts),
                               process=True)


# Table 1 of the seed paper: mean length x width (mm) and the middle of the thickness range.
TABLE1_SIZES_MM = {
    "single_bud": (19.6, 3.8, 0.16),
    "one_bud_one_leaf": (29.5, 13.8, 0.205),
    "one_bud_two_leaves": (45.2, 29.3, 0.27),
}
STEM_WIDTH_MM = 1.6  # flattened stem/petiole strip


LEAF_WIDTH_TO_LENGTH = 0.42  # tea blades are about 2.4 times as long as wide


def _one_bud_one_leaf(L: float, W: float, t: float, leaf_len: float, angle: float) -> LeafShape:
    node = 3.0
    leaf = Blade("leaf", (node - 0.5, 0.0), angle, leaf_len, LEAF_WIDTH_TO_LENGTH * leaf_len, 0.75, 1.0)
    bud = Blade("bud", (node, 0.0), -4.0, 0.62 * leaf_len, 3.0, 0.5, 1.3)
    stem = Strip("stem", (0.0, 0.0), (node + 1.5, 0.0), STEM_WIDTH_MM)
    return LeafShape("one_bud_one_leaf", (stem, bud, leaf), t,
                     f"one bud and one leaf, fitted to {L} x {W} mm (Table 1 means), {t} mm thick")


def _one_bud_two_leaves(L: float, W: float, t: float, leaf_len: float, angle: float) -> LeafShape:
    node1, node2 = 6.0, 16.0
    leaf_wid = LEAF_WIDTH_TO_LENGTH * leaf_len
    stem = Strip("stem", (0.0, 0.0), (node2 + 1.5, 0.0), STEM_WIDTH_MM)
    leaf1 = Blade("leaf_2", (node1, 0.0), -angle, leaf_len, leaf_wid, 0.75, 1.0)  # older, larger leaf
    leaf2 = Blade("leaf_1", (node2, 0.0), angle, 0.7 * leaf_len, 0.7 * leaf_wid, 0.75, 1.0)  # younger
    bud = Blade("bud", (node2 + 0.5, 0.0), 2.0, 0.5 * leaf_len, 3.6, 0.5, 1.3)
    return LeafShape("one_bud_two_leaves", (stem, bud, leaf2, leaf1), t,
                     f"one bud and two leaves, fitted to {L} x {W} mm (Table 1 means), {t} mm thick")


def leaf_shape(name: str) -> LeafShape:
    """The parametric outline of a built-in component, fitted to Table 1's mean L x W."""
    if name not in TABLE1_SIZES_MM:
        raise DemcalError(f"unknown leaf component '{name}'; use one of {sorted(TABLE1_SIZES_MM)}",
                          field="template")
    L, W, t = TABLE1_SIZES_MM[name]
    if name == "single_bud":
        bud = Blade("bud", (0.0, 0.0), 0.0, L, W, 0.5, 1.3)
        return LeafShape(name, (bud,), t, f"single bud, {L} x {W} mm (Table 1 means), {t} mm thick")
    build = _one_bud_one_leaf if name == "one_bud_one_leaf" else _one_bud_two_leaves
    from scipy.optimize import least_squares

    def misfit(p: np.ndarray) -> np.ndarray:
        lo, hi = build(L, W, t, p[0], p[1]).bounds_mm()
        return (hi - lo) - np.array([L, W])

    # fit blade length and its angle to the stem so the bounding box is the target L x W
    fit = least_squares(misfit, x0=[0.8 * L, 25.0], bounds=([0.2 * L, 5.0], [1.2 * L, 70.0]), xtol=1e-12)
    shape = build(L, W, t, fit.x[0], fit.x[1])
    lo, hi = shape.bounds_mm()
    if not np.allclose(hi - lo, (L, W), rtol=1e-3):
        raise RuntimeError(f"outline fit of {name} did not converge: {hi - lo}")  # programming error
    return shape


LATTICE_ORIGIN_REL = (0.5, 0.0, 0.0)  # lattice anchor in units of r: a row runs along the stem axis


def lattice_origin(sphere_radius: float) -> np.ndarray:
    """Where the built-in templates anchor their lattice (m): one row on the stem axis y = 0."""
    return np.asarray(LATTICE_ORIGIN_REL) * sphere_radius


def build_leaf_template(
    name: str,
    sphere_radius: float = 0.25e-3,
    *,
    density: float = TEA_DENSITY,
    contact_radius_factor: float = PAPER_CONTACT_RADIUS_FACTOR,
    recentre: bool = True,
) -> Template:
    """Spheres (one triangular layer on the mid-surface) filling a parametric component outline.

    Bond parameters are the paper's Table 3 values; use
    :func:`demcal.particles.scaling.coarse_template` for a bending-stiffness-preserving coarse model.
    """
    if not np.isfinite(sphere_radius) or sphere_radius <= 0:
        raise DemcalError(f"must be a finite number > 0, got {sphere_radius}; set a positive radius in m", field="sphere_radius")
    shape = leaf_shape(name)
    if sphere_radius * 2 < shape.thickness_mm * MM:
        raise DemcalError(
            f"sphere diameter {2 * sphere_radius * 1e3:g} mm is below the leaf thickness "
            f"{shape.thickness_mm} mm: the parametric builder makes one layer; fill the mesh instead",
            field="sphere_radius")
    width_mm = TABLE1_SIZES_MM[name][1] if name in TABLE1_SIZES_MM else None
    # a sphere more than twice as wide as the component no longer describes it (the coarse quick
    # preset's 4 mm spheres on the 3.8 mm bud are about as wide as it: 5 of them, still a chain)
    if width_mm is not None and sphere_radius > width_mm * MM:
        raise DemcalError(
            f"sphere diameter {2 * sphere_radius * 1e3:g} mm is more than twice the {name}'s width {width_mm:g} mm "
            f"(Table 1: {TABLE1_SIZES_MM[name][0]:g} x {width_mm:g} mm): a few spheres much wider than the leaf, "
            f"their density scaled down to keep its mass, are no model of it; use a radius of at most "
            f"{width_mm:g} mm (the paper: 0.25; coarse 0.5, 1.0 or 2.0)", field="sphere_radius")
    lo, hi = shape.bounds_mm() * MM
    origin = lattice_origin(sphere_radius)
    xy, kind = lattice_columns(np.append(lo, 0.0), np.append(hi, 0.0), sphere_radius, origin, "hexagonal")
    xy = xy[kind == 0]
    part = shape.part_of(xy / MM)
    keep = part >= 0
    if not np.any(keep):
        raise DemcalError(f"no sphere of radius {sphere_radius * 1e3:g} mm fits the {name} outline",
                          field="sphere_radius")
    centres = np.column_stack([xy[keep], np.zeros(int(keep.sum()))])
    radii = np.full(len(centres), float(sphere_radius))
    bonds = find_bonds(centres, radii, contact_radius_factor=contact_radius_factor)
    if recentre:
        centres = centres - centres.mean(axis=0)
    return Template(name=name, centres=centres, radii=radii, bonds=bonds, density=density,
                    contact_radius=contact_radius_factor * sphere_radius, part_ids=part[keep],
                    part_names=shape.part_names, description=shape.description)
