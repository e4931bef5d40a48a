"""The built-in tea templates (shipped npz files) and the script that regenerates them.

    python -m demcal.particles.builtin [--docs docs/img]

rebuilds src/demcal/data/templates/*.npz (r = 0.25, 0.5, 1.0 mm), the slab meshes
src/demcal/data/meshes/*.stl (mm) and, with --docs, the template pictures.
"""

from __future__ import annotations

import argparse
from importlib import resources
from pathlib import Path

import numpy as np

from demcal.errors import DemcalError
from demcal.particles.scaling import REFERENCE_RADIUS, scaled_to_reference
from demcal.particles.shapes import TABLE1_SIZES_MM, build_leaf_template, leaf_shape
from demcal.particles.template import Template, find_bonds

BUILTIN_NAMES = tuple(TABLE1_SIZES_MM)
SHIPPED_RADII = (0.25e-3, 0.5e-3, 1.0e-3)
# Seed paper, section 2.5.2: sphere counts of the scanned models at r = 0.25 mm.
PAPER_SPHERE_COUNTS = {"single_bud": 284, "one_bud_one_leaf": 2286, "one_bud_two_leaves": 4608}


def template_filename(name: str, sphere_radius: float) -> str:
    return f"{name}_r{sphere_radius * 1e3:.2f}mm.npz"


def mesh_filename(name: str) -> str:
    return f"{name}.stl"


def _data_dir(kind: str) -> Path:
    return Path(str(resources.files("demcal") / "data" / kind))


def builtin_mesh_path(name: str) -> Path:
    """Path of the shipped STL (mm) of a built-in component."""
    _check_name(name)
    return _data_dir("meshes") / mesh_filename(name)


def _check_name(name: str) -> None:
    if name not in BUILTIN_NAMES:
        raise DemcalError(f"unknown built-in template '{name}'; use one of {list(BUILTIN_NAMES)}",
                          field="template")


def build_builtin_template(name: str, sphere_radius: float = REFERENCE_RADIUS) -> Template:
    """Build a built-in component at any radius; coarser than 0.25 mm -> scaled bonds/density."""
    _check_name(name)
    t = build_leaf_template(name, sphere_radius)
    if sphere_radius > REFERENCE_RADIUS * (1 + 1e-9):
        t = scaled_to_reference(t, build_leaf_template(name, REFERENCE_RADIUS))
    return t


def load_builtin_template(name: str, sphere_radius: float = REFERENCE_RADIUS,
                          contact_radius: float | None = None) -> Template:
    """A shipped tea template (radius 0.25, 0.5 or 1.0 mm); other radii are built on the fly.

    contact_radius (m): form the bonds with this contact radius instead of the paper's 1.2 x r
    (the shipped files use 1.2 r, i.e. 0.3 mm at r = 0.25 mm).
    """
    _check_name(name)
    if not (np.isfinite(sphere_radius) and sphere_radius > 0):
        raise DemcalError(f"must be a finite number > 0, got {sphere_radius}; set a radius in m (e.g. 0.25e-3)",
                          field="sphere_radius")
    template = None
    for r in SHIPPED_RADII:
        if abs(sphere_radius - r) <= 1e-9:
            path = _data_dir("templates") / template_filename(name, r)
            if path.is_file():
                template = Template.load(path)
    if template is None:
        template = build_builtin_template(name, sphere_radius)
    if contact_radius is not None and abs(contact_radius - template.contact_radius) > 1e-12:
        if not contact_radius >= sphere_radius:
            raise DemcalError(f"must be >= the sphere radius {sphere_radius} m (got {contact_radius}); "
                              "the paper used 1.2 x the radius", field="contact_radius")
        bonds = find_bonds(template.centres, template.radii, contact_radius=contact_radius)
        template = template.replace(bonds=bonds, contact_radius=contact_radius)
    return template


def regenerate(docs_img: Path | None = None) -> list[Path]:
    """Rebuild the shipped files; returns the paths written."""
    from demcal.particles.render import render_template

    written = []
    tdir, mdir = _data_dir("templates"), _data_dir("meshes")
    tdir.mkdir(parents=True, exist_ok=True)
    mdir.mkdir(parents=True, exist_ok=True)
    for name in BUILTIN_NAMES:
        mesh = leaf_shape(name).mesh()
        written.append(mdir / mesh_filename(name))
        mesh.export(written[-1])
        for r in SHIPPED_RADII:
            t = build_builtin_template(name, r)
            written.append(t.save(tdir / template_filename(name, r)))
            if docs_img is not None:
                written.append(render_template(t, Path(docs_img) / f"template_{name}_r{r * 1e3:.2f}mm.png"))
    return written


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--docs", type=Path, default=None, help="also write PNG pictures to this folder")
    a = p.parse_args()
    for path in regenerate(a.docs):
        print(f"{path}  {path.stat().st_size / 1024:.1f} KiB")


if __name__ == "__main__":
    main()
