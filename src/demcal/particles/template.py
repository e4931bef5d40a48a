"""Bonded multi-sphere templates: one leaf component as spheres + bonds in a body frame.

A Template is the plain value the rest of demcal consumes: sphere centres (body
frame, metres, origin at the centre of mass), radii, the bond list, the material
density, the contact radius used to form the bonds, and the Bonding V2 parameters
recommended for this sphere size (the paper's Table 3 at r = 0.25 mm; scaled for
coarse templates, see :mod:`demcal.particles.scaling`).
"""

from __future__ import annotations

import csv
import io
import re
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from demcal.errors import (DemcalError, check_input_file, one_line, prepare_output_file, read_text,
                            write_atomic)

# Seed paper, Table 3 (Bonding V2 parameters of tea granules), SI units.
PAPER_BOND_NORMAL_STIFFNESS_PER_AREA = 5e9  # N/m^3
PAPER_BOND_SHEAR_STIFFNESS_PER_AREA = 3e9  # N/m^3
PAPER_BOND_CRITICAL_NORMAL_STRESS = 1.6e9  # Pa (1.6e3 MPa)
PAPER_BOND_CRITICAL_SHEAR_STRESS = 1.2e9  # Pa (1.2e3 MPa)
# Seed paper, section 2.2 / Table 2: density of fresh tea leaves.
TEA_DENSITY = 851.4  # kg/m^3
# Seed paper, section 2.5.2: contact radius 0.3 mm for physical radius 0.25 mm.
PAPER_CONTACT_RADIUS_FACTOR = 1.2

_FORMAT_VERSION = 1


def _readonly(a: np.ndarray) -> np.ndarray:
    a = np.array(a, copy=True)
    a.setflags(write=False)
    return a


def find_bonds(
    centres: np.ndarray,
    radii: np.ndarray,
    contact_radius: float | None = None,
    contact_radius_factor: float | None = None,
) -> np.ndarray:
    """Pairs (i < j) of spheres whose contact spheres overlap: |x_i - x_j| < rc_i + rc_j.

    The contact radius is either a length (``contact_radius``, metres, the same for every
    sphere) or a factor of each sphere's physical radius (``contact_radius_factor``; the
    paper used 0.3 mm / 0.25 mm = 1.2). Returns an (m, 2) int64 array sorted by (i, j).
    """
    centres = np.asarray(centres, dtype=np.float64).reshape(-1, 3)
    radii = np.asarray(radii, dtype=np.float64).reshape(-1)
    if (contact_radius is None) == (contact_radius_factor is None):
        raise DemcalError(
            "give exactly one of contact_radius (a length in m) or contact_radius_factor "
            "(a multiple of the physical radius, the paper used 1.2)",
            field="contact_radius",
        )
    if contact_radius is not None:
        if not np.isfinite(contact_radius) or contact_radius <= 0:
            raise DemcalError(f"must be a finite number > 0, got {contact_radius}; set a positive length in m",
                              field="contact_radius")
        rc = np.full(len(radii), float(contact_radius))
    else:
        if not np.isfinite(contact_radius_factor) or contact_radius_factor <= 0:
            raise DemcalError(
                f"must be a finite number > 0, got {contact_radius_factor}; the paper used 1.2",
                field="contact_radius_factor",
            )
        rc = radii * float(contact_radius_factor)
    if len(centres) < 2:
        return np.zeros((0, 2), dtype=np.int64)
    # Bonding V2 bond formation: contact spheres (radius rc) overlap.
    pairs = cKDTree(centres).query_pairs(r=2.0 * float(rc.max()), output_type="ndarray")
    if len(pairs) == 0:
        return np.zeros((0, 2), dtype=np.int64)
    dist = np.linalg.norm(centres[pairs[:, 0]] - centres[pairs[:, 1]], axis=1)
    keep = dist < rc[pairs[:, 0]] + rc[pairs[:, 1]]
    pairs = np.sort(pairs[keep], axis=1).astype(np.int64)
    order = np.lexsort((pairs[:, 1], pairs[:, 0]))
    return pairs[order]


def connected_components(n: int, bonds: np.ndarray) -> np.ndarray:
    """Label of the bonded body each sphere belongs to (0..k-1): the bond graph's components."""
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as graph_components

    pairs = np.asarray(bonds, dtype=np.int64).reshape(-1, 2)
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    return graph_components(graph, directed=False)[1]


@dataclass(frozen=True, eq=False)
class Template:
    """A bonded multi-sphere particle template (one leaf component), SI units.

    centres: (n, 3) sphere centres in the body frame, m (origin at the centre of mass)
    radii: (n,) physical sphere radii, m
    bonds: (m, 2) int sphere index pairs (i < j), formed by the contact-radius rule
    density: material density, kg/m^3 (each sphere carries it, as in EDEM)
    contact_radius: bond-detection radius used to form ``bonds``, m
    part_ids / part_names: which component (stem, bud, leaf...) each sphere belongs to
    bond_*: Bonding V2 parameters recommended for this sphere size (Table 3 at 0.25 mm)
    """

    name: str
    centres: np.ndarray
    radii: np.ndarray
    bonds: np.ndarray
    density: float
    contact_radius: float
    part_ids: np.ndarray | None = None
    part_names: tuple[str, ...] = ("body",)
    bond_normal_stiffness_per_area: float = PAPER_BOND_NORMAL_STIFFNESS_PER_AREA
    bond_shear_stiffness_per_area: float = PAPER_BOND_SHEAR_STIFFNESS_PER_AREA
    bond_critical_normal_stress: float = PAPER_BOND_CRITICAL_NORMAL_STRESS
    bond_critical_shear_stress: float = PAPER_BOND_CRITICAL_SHEAR_STRESS
    bond_radius_scale: float = 1.0
    description: str = ""

    def __post_init__(self) -> None:
        f = f"template[{self.name}]"
        centres = np.asarray(self.centres, dtype=np.float64)
        if centres.ndim != 2 or centres.shape[1] != 3:
            raise DemcalError(f"centres must have shape (n, 3), got {centres.shape}", field=f"{f}.centres")
        n = centres.shape[0]
        radii = np.asarray(self.radii, dtype=np.float64).reshape(-1)
        if radii.shape != (n,):
            raise DemcalError(f"radii must have {n} entries (one per centre), got {radii.shape[0]}",
                              field=f"{f}.radii")
        if n == 0:
            raise DemcalError("a template needs at least one sphere", field=f"{f}.centres")
        if not (np.all(np.isfinite(centres)) and np.all(np.isfinite(radii))):
            raise DemcalError("centres and radii must be finite numbers", field=f"{f}.centres")
        if np.any(radii <= 0):
            raise DemcalError(f"every radius must be > 0, smallest is {radii.min()}", field=f"{f}.radii")
        bonds = np.asarray(self.bonds, dtype=np.int64).reshape(-1, 2)
        if len(bonds) and (bonds.min() < 0 or bonds.max() >= n):
            raise DemcalError(f"bond indices must be in 0..{n - 1}", field=f"{f}.bonds")
        if len(bonds) and np.any(bonds[:, 0] == bonds[:, 1]):
            raise DemcalError("a sphere cannot be bonded to itself", field=f"{f}.bonds")
        for key in ("density", "contact_radius", "bond_normal_stiffness_per_area",
                    "bond_shear_stiffness_per_area", "bond_critical_normal_stress",
                    "bond_critical_shear_stress", "bond_radius_scale"):
            v = float(getattr(self, key))
            if not np.isfinite(v) or v <= 0:
                raise DemcalError(f"must be a finite number > 0, got {v}", field=f"{f}.{key}")
            object.__setattr__(self, key, v)
        part_ids = (np.zeros(n, dtype=np.int64) if self.part_ids is None
                    else np.asarray(self.part_ids, dtype=np.int64).reshape(-1))
        names = tuple(str(s) for s in self.part_names)
        if part_ids.shape != (n,) or part_ids.min() < 0 or part_ids.max() >= len(names):
            raise DemcalError(f"part_ids must be {n} indices into part_names {names}", field=f"{f}.part_ids")
        object.__setattr__(self, "centres", _readonly(centres))
        object.__setattr__(self, "radii", _readonly(radii))
        object.__setattr__(self, "bonds", _readonly(bonds))
        object.__setattr__(self, "part_ids", _readonly(part_ids))
        object.__setattr__(self, "part_names", names)
        object.__setattr__(self, "name", str(self.name))

    # --- derived quantities ------------------------------------------------------
    @property
    def n_spheres(self) -> int:
        return int(self.centres.shape[0])

    @property
    def n_bonds(self) -> int:
        return int(self.bonds.shape[0])

    @property
    def sphere_volumes(self) -> np.ndarray:
        # volume of a sphere, 4/3 pi r^3
        return 4.0 / 3.0 * np.pi * self.radii**3

    @property
    def mass(self) -> float:
        """Total mass, kg: density x sum of sphere volumes (lattice spheres do not overlap)."""
        return float(self.density * self.sphere_volumes.sum())

    @property
    def centre_of_mass(self) -> np.ndarray:
        w = self.sphere_volumes
        return (self.centres * w[:, None]).sum(axis=0) / w.sum()

    @property
    def bounding_size(self) -> np.ndarray:
        """(3,) extent of the sphere surfaces along the body axes, m."""
        lo = (self.centres - self.radii[:, None]).min(axis=0)
        hi = (self.centres + self.radii[:, None]).max(axis=0)
        return hi - lo

    @property
    def n_bodies(self) -> int:
        """Number of separate bonded bodies (1 for a well-formed leaf)."""
        return int(connected_components(self.n_spheres, self.bonds).max() + 1)

    def bond_parameters(self):
        """The recommended Bonding V2 parameters as the engine's BondParameters."""
        from demcal.dem import BondParameters  # engine contract

        return BondParameters(
            normal_stiffness_per_area=self.bond_normal_stiffness_per_area,
            shear_stiffness_per_area=self.bond_shear_stiffness_per_area,
            critical_normal_stress=self.bond_critical_normal_stress,
            critical_shear_stress=self.bond_critical_shear_stress,
            radius_scale=self.bond_radius_scale,
        )

    def placed(self, rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
        """World positions (n, 3) of the sphere centres: x = R @ c + t."""
        R = np.asarray(rotation, dtype=np.float64)
        t = np.asarray(translation, dtype=np.float64).reshape(-1)
        if R.shape != (3, 3) or t.shape != (3,):
            raise DemcalError(f"rotation must be (3, 3) and translation (3,), got {R.shape} and {t.shape}",
                              field="placed.rotation")
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise DemcalError("rotation must be a proper rotation matrix (orthonormal, det +1)",
                              field="placed.rotation")
        return self.centres @ R.T + t

    def replace(self, **changes) -> "Template":
        """A copy with some fields changed (bonds are not recomputed)."""
        kw = {k: getattr(self, k) for k in (
            "name", "centres", "radii", "bonds", "density", "contact_radius", "part_ids", "part_names",
            "bond_normal_stiffness_per_area", "bond_shear_stiffness_per_area",
            "bond_critical_normal_stress", "bond_critical_shear_stress", "bond_radius_scale", "description")}
        kw.update(changes)
        return Template(**kw)

    # --- files -------------------------------------------------------------------
    def save(self, path: str | Path) -> Path:
        """Write the template as a compressed .npz (no pickles)."""
        path = Path(path)
        if path.suffix != ".npz":
            raise DemcalError(f"template files end in .npz, got '{path.name}'", field="path")
        prepare_output_file(path, field="path")
        buffer = io.BytesIO()
        np.savez_compressed(
            buffer,
            format_version=np.int64(_FORMAT_VERSION),
            name=np.str_(self.name),
            description=np.str_(self.description),
            centres=self.centres.astype(np.float64),
            radii=self.radii.astype(np.float64),
            bonds=self.bonds.astype(np.int32),
            density=np.float64(self.density),
            contact_radius=np.float64(self.contact_radius),
            part_ids=self.part_ids.astype(np.int8 if len(self.part_names) < 100 else np.int32),
            part_names=np.array(self.part_names, dtype=np.str_),
            bond_normal_stiffness_per_area=np.float64(self.bond_normal_stiffness_per_area),
            bond_shear_stiffness_per_area=np.float64(self.bond_shear_stiffness_per_area),
            bond_critical_normal_stress=np.float64(self.bond_critical_normal_stress),
            bond_critical_shear_stress=np.float64(self.bond_critical_shear_stress),
            bond_radius_scale=np.float64(self.bond_radius_scale),
        )
        return write_atomic(path, buffer.getvalue())  # never a half-written template

    @classmethod
    def load(cls, path: str | Path) -> "Template":
        path = check_input_file(path, field="path", what="template .npz")
        if not zipfile.is_zipfile(path):  # numpy would take other bytes for a pickle and suggest allow_pickle
            raise DemcalError(f"'{path}' is not an .npz archive (not a zip file); give a template written by "
                              "Template.save or `demcal particles ... --out T.npz`", field="path")
        try:
            with np.load(path, allow_pickle=False) as z:
                d = {k: z[k] for k in z.files}
        except Exception as exc:  # noqa: BLE001 - any unreadable file is a user error
            reason = "it holds Python objects, which demcal never writes" if "pickle" in str(exc) else one_line(exc)
            raise DemcalError(f"'{path}' is not a demcal template .npz ({reason})", field="path") from None
        missing = {"centres", "radii", "bonds", "density", "contact_radius"} - set(d)
        if missing:
            raise DemcalError(f"'{path}' lacks {sorted(missing)}; write it with Template.save", field="path")
        scalars = {k: float(d[k]) for k in (
            "bond_normal_stiffness_per_area", "bond_shear_stiffness_per_area",
            "bond_critical_normal_stress", "bond_critical_shear_stress", "bond_radius_scale") if k in d}
        return cls(
            name=str(d.get("name", path.stem)),
            centres=d["centres"],
            radii=d["radii"],
            bonds=d["bonds"],
            density=float(d["density"]),
            contact_radius=float(d["contact_radius"]),
            part_ids=d.get("part_ids"),
            part_names=tuple(str(s) for s in d.get("part_names", np.array(["body"]))),
            description=str(d.get("description", "")),
            **scalars,
        )

    def to_edem_csv(self, path: str | Path, length_unit: str = "mm") -> Path:
        """Export radius, id, x, y, z (what the paper exported from EDEM), ids 1..n."""
        scale = _unit_scale(length_unit, "length_unit")
        path = prepare_output_file(path, field="path")
        fh = io.StringIO(newline="")
        w = csv.writer(fh)
        w.writerow([f"radius ({length_unit})", "id", f"x ({length_unit})", f"y ({length_unit})",
                    f"z ({length_unit})"])
        for i in range(self.n_spheres):
            c = self.centres[i] / scale
            w.writerow([repr(float(self.radii[i] / scale)), i + 1, repr(float(c[0])),
                        repr(float(c[1])), repr(float(c[2]))])
        return write_atomic(path, fh.getvalue())

    @classmethod
    def from_edem_csv(
        cls,
        path: str | Path,
        *,
        name: str | None = None,
        density: float = TEA_DENSITY,
        length_unit: str | None = None,
        contact_radius: float | None = None,
        contact_radius_factor: float | None = None,
        recentre: bool = True,
    ) -> "Template":
        """Read an EDEM-style sphere export (columns radius, id, x, y, z; any order, extra columns ok).

        Bonds are not in such files: they are formed by the contact-radius rule (default the
        paper's factor 1.2). The length unit comes from the header ("x (mm)", "X [m]") or
        ``length_unit``; when neither says, it is an error rather than a guess.
        """
        path = Path(path)
        text = read_text(path, field="path", what="sphere CSV (radius,id,x,y,z)")
        rows = list(csv.reader(io.StringIO(text)))
        header_at = None
        for k, row in enumerate(rows):
            low = [c.strip().lower() for c in row]
            if any(c.startswith("radius") for c in low) and sum(_axis_of(c) is not None for c in low) == 3:
                header_at = k
                break
        if header_at is None:
            raise DemcalError(f"'{path}' has no header row naming radius, x, y and z columns; "
                              "add one (radius,id,x,y,z)", field="csv.header")
        header = [c.strip() for c in rows[header_at]]
        low = [c.lower() for c in header]
        col = {"radius": next(i for i, c in enumerate(low) if c.startswith("radius"))}
        for i, c in enumerate(low):
            ax = _axis_of(c)
            if ax is not None:
                col[ax] = i
            if re.fullmatch(r"(particle\s*)?id(\s*\(.*\))?", c):
                col["id"] = i
        units = {m.group(1) for c in (header[col[k]] for k in ("radius", "x", "y", "z"))
                 for m in [re.search(r"[\(\[]\s*(m|mm|cm|um)\s*[\)\]]", c.lower())] if m}
        if len(units) > 1:
            raise DemcalError(f"columns use different units {sorted(units)}; use one length unit",
                              field="csv.header")
        unit = length_unit or (units.pop() if units else None)
        if unit is None:
            raise DemcalError("the header does not say the length unit; pass length_unit='mm' or 'm' "
                              "(or write 'x (mm)' in the header)", field="length_unit")
        scale = _unit_scale(unit, "length_unit")
        data = []
        for k, row in enumerate(rows[header_at + 1:], start=header_at + 2):
            if not row or all(not c.strip() for c in row):
                continue
            try:
                vals = [float(row[col[c]]) for c in ("radius", "x", "y", "z")]
                ident = float(row[col["id"]]) if "id" in col else float(len(data))
            except (ValueError, IndexError) as exc:
                raise DemcalError(f"line {k} of '{path}' is not numeric in radius/x/y/z ({exc})",
                                  field="csv.row") from exc
            data.append([ident] + vals)
        if not data:
            raise DemcalError(f"'{path}' has a header but no sphere rows", field="csv.row")
        arr = np.array(data)
        arr = arr[np.argsort(arr[:, 0], kind="stable")]
        radii = arr[:, 1] * scale
        centres = arr[:, 2:5] * scale
        if contact_radius is None and contact_radius_factor is None:
            contact_radius_factor = PAPER_CONTACT_RADIUS_FACTOR
        bonds = find_bonds(centres, radii, contact_radius, contact_radius_factor)
        rc = contact_radius if contact_radius is not None else float(np.max(radii) * contact_radius_factor)
        if recentre:
            w = radii**3
            centres = centres - (centres * w[:, None]).sum(0) / w.sum()
        return cls(name=name or path.stem, centres=centres, radii=radii, bonds=bonds,
                   density=density, contact_radius=rc)


def _axis_of(col: str) -> str | None:
    m = re.fullmatch(r"(position\s*)?([xyz])(\s*[\(\[].*[\)\]])?", col.strip().lower())
    return m.group(2) if m else None


_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6}


def _unit_scale(unit: str, field: str) -> float:
    try:
        return _UNITS[unit]
    except KeyError:
        raise DemcalError(f"unknown length unit '{unit}'; use one of {sorted(_UNITS)}", field=field) from None
