"""`demcal particles ...`: build, fill, inspect and draw bonded leaf templates."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer

from demcal.errors import DemcalError, prepare_output_file, refield, warn
from demcal.lab.properties import DENSEST_MATERIAL_KG_M3

app = typer.Typer(help="Bonded multi-sphere leaf templates: from scans (STL/OBJ/PLY) or Table 1 sizes.",
                  no_args_is_help=True)


def _check_outputs(out: Optional[Path], csv: Optional[Path], png: Optional[Path]) -> None:
    """Every output path writable before the template is built (nothing is lost, nothing partial)."""
    given = [p.resolve() for p in (out, csv, png) if p is not None]
    if len(set(given)) != len(given):
        raise DemcalError("--out, --csv and --png must name different files", field="--out")
    if out is not None:
        prepare_output_file(out, field="--out", suffixes=(".npz",))
    if csv is not None:
        prepare_output_file(csv, field="--csv", suffixes=(".csv",))
    if png is not None:
        prepare_output_file(png, field="--png", suffixes=(".png",))


def _write(template, out: Optional[Path], csv: Optional[Path], png: Optional[Path]) -> None:
    """Write the requested files; if one fails, the ones this command wrote are removed again."""
    written: list[Path] = []
    try:
        if out is not None:
            written.append(template.save(out))
        if csv is not None:
            written.append(template.to_edem_csv(csv))
        if png is not None:
            from demcal.particles.render import render_template

            written.append(render_template(template, png))
    except BaseException:
        for path in written:
            path.unlink(missing_ok=True)
        raise


def _check_bodies(template) -> None:
    if template.n_bodies > 1:
        warn(f"the template falls apart into {template.n_bodies} separately bonded bodies "
             f"({template.n_spheres} spheres, {template.n_bonds} bonds); a leaf should be one body: "
             "check the mesh (separate shells?) or raise the contact radius", field=template.name)


def _summary(template) -> dict:
    return {"name": template.name, "n_spheres": template.n_spheres, "n_bonds": template.n_bonds,
            "n_bodies": template.n_bodies, "sphere_radius_mm": float(template.radii.max() * 1e3),
            "contact_radius_mm": template.contact_radius * 1e3, "mass_mg": template.mass * 1e6,
            "density_kg_m3": template.density,
            "bounding_size_mm": [round(float(v) * 1e3, 4) for v in template.bounding_size],
            "bond_normal_stiffness_per_area": template.bond_normal_stiffness_per_area,
            "bond_shear_stiffness_per_area": template.bond_shear_stiffness_per_area,
            "bond_critical_normal_stress": template.bond_critical_normal_stress,
            "bond_critical_shear_stress": template.bond_critical_shear_stress,
            "parts": list(template.part_names)}


@app.command("fill")
def fill(
    mesh: Path = typer.Argument(..., help="closed surface mesh of the leaf (STL, OBJ, PLY)"),
    radius_mm: float = typer.Option(0.25, "--radius-mm", help="sphere radius (the paper: 0.25)"),
    contact_factor: float = typer.Option(1.2, "--contact-factor", help="contact radius / radius (paper: 1.2)"),
    mesh_unit: str = typer.Option("mm", "--mesh-unit", help="length unit of the mesh file: m, cm, mm, um"),
    lattice: str = typer.Option("hexagonal", "--lattice", help="hexagonal (close packed) or square (cubic)"),
    align: bool = typer.Option(True, "--align/--no-align",
                               help="first turn the scan onto its principal axes (flat in xy), as fill_mesh does"),
    density: float = typer.Option(851.4, "--density", help="kg/m^3 (fresh tea: 851.4)"),
    out: Optional[Path] = typer.Option(None, "--out", help="write the template (.npz)"),
    csv: Optional[Path] = typer.Option(None, "--csv", help="write radius,id,x,y,z (mm) as EDEM exports"),
    png: Optional[Path] = typer.Option(None, "--png", help="write a picture of spheres and bonds"),
) -> None:
    """Fill a scanned leaf with equal spheres and bond them (one layer where thinner than a sphere)."""
    from demcal.particles.fill import fill_mesh

    _check_outputs(out, csv, png)
    if not (math.isfinite(density) and 0 < density <= DENSEST_MATERIAL_KG_M3):
        raise DemcalError(f"must be a finite density in kg/m^3 between 0 and {DENSEST_MATERIAL_KG_M3:g} (osmium), "
                          f"got {density}; fresh tea leaves: 851.4", field="--density")
    t = fill_mesh(mesh, radius_mm * 1e-3, mesh_unit=mesh_unit, lattice=lattice, align=align,
                  density=density, contact_radius_factor=contact_factor)
    _write(t, out, csv, png)
    _check_bodies(t)
    summary = _summary(t)
    summary.update(_mesh_mass(mesh, mesh_unit, t))
    typer.echo(json.dumps(summary, indent=2))


# a sphere model this much heavier or lighter than its scan is worth a word (a thick part fills at
# the close packing's 0.74 less an unfilled rim, so lighter is expected down to ~0.6)
MASS_RATIO_WARN = (0.5, 1.5)


def _mesh_mass(mesh: Path, mesh_unit: str, template) -> dict:
    """The scanned leaf's own mass (mesh volume x density) beside the spheres', and a warning when
    their ratio leaves MASS_RATIO_WARN: spheres centred inside the surface stand out of it by
    up to r, so a part a few diameters thin or less (a leaf blade, a bud) is filled heavier than it is
    (one hexagonal layer holds 2 pi r / (3 sqrt 3) = 1.21 r of sphere volume per unit area, so a
    sheet t < 2r thick comes out 1.21 r / t times its mass; a thick part, the close packing's 0.74).
    The paper's EDEM fill keeps the density and so the heavier model."""
    from demcal.particles.fill import check_closed_mesh, load_mesh

    volume = float(check_closed_mesh(load_mesh(mesh, mesh_unit)).volume)  # m^3
    mesh_mass = template.density * volume
    ratio = template.mass / mesh_mass
    if not MASS_RATIO_WARN[0] <= ratio <= MASS_RATIO_WARN[1]:
        why = (f"spheres centred inside the scan stand up to {1e3 * template.radii.max():g} mm out of its surface, "
               "which weighs on a part a few diameters thin or less" if ratio > 1 else
               "the lattice leaves its voids (close packing fills 74 %) and a rim under the surface unfilled")
        warn(f"the spheres weigh {ratio:.2f} x the scanned leaf ({template.mass * 1e6:.3g} mg against "
             f"{mesh_mass * 1e6:.3g} mg = mesh volume x density): {why}. To keep the leaf's mass give "
             f"--density {template.density / ratio:.4g}, or a smaller --radius-mm; the paper's fill keeps the density",
             field=template.name)
    return {"mesh_volume_mm3": round(volume * 1e9, 6), "mesh_mass_mg": mesh_mass * 1e6,
            "mass_ratio_spheres_to_mesh": round(ratio, 4)}


@app.command("builtin")
def builtin(
    name: str = typer.Argument(..., help="single_bud, one_bud_one_leaf or one_bud_two_leaves"),
    radius_mm: float = typer.Option(0.25, "--radius-mm", help="0.25 (paper), coarse 0.5 or 1.0, or any"),
    out: Optional[Path] = typer.Option(None, "--out", help="write the template (.npz)"),
    csv: Optional[Path] = typer.Option(None, "--csv", help="write radius,id,x,y,z (mm)"),
    png: Optional[Path] = typer.Option(None, "--png", help="write a picture"),
) -> None:
    """A built-in tea template (Table 1 sizes); coarse radii keep the leaf's mass and bending stiffness."""
    from demcal.particles.builtin import load_builtin_template

    _check_outputs(out, csv, png)
    if not (math.isfinite(radius_mm) and radius_mm > 0):
        raise DemcalError(f"must be a finite number of millimetres > 0, got {radius_mm:g} (the paper: 0.25)",
                          field="--radius-mm")
    try:
        t = load_builtin_template(name, radius_mm * 1e-3)
    except DemcalError as exc:  # the builder names its argument (m); here the option is --radius-mm
        raise refield(exc, {"sphere_radius": "--radius-mm"}, exc.field or "name") from None
    _write(t, out, csv, png)
    _check_bodies(t)
    typer.echo(json.dumps(_summary(t), indent=2))


@app.command("info")
def info(
    path: Path = typer.Argument(..., help="a template .npz, or an EDEM CSV (radius,id,x,y,z)"),
    length_unit: Optional[str] = typer.Option(None, "--length-unit", help="CSV unit if its header has none"),
    png: Optional[Path] = typer.Option(None, "--png", help="write a picture"),
) -> None:
    """Print a template's counts, size, mass and bond parameters."""
    from demcal.particles.template import Template

    _check_outputs(None, None, png)
    if path.suffix.lower() == ".csv":
        t = Template.from_edem_csv(path, length_unit=length_unit)
    elif path.suffix.lower() == ".npz":
        t = Template.load(path)
    else:
        raise DemcalError(f"'{path.name}' is neither a .npz template nor a .csv export", field="path")
    _write(t, None, None, png)
    _check_bodies(t)
    typer.echo(json.dumps(_summary(t), indent=2))
