"""`demcal lab ...`: intrinsic properties from bench readings (Eq. 1-4).

The group is exported as ``app``; other lab commands (e.g. ``repose-photo``) join it here.
"""

from __future__ import annotations

import math
from pathlib import Path

import typer
from rich.console import Console
from rich.table import Table as RichTable

from demcal.errors import strict_json

app = typer.Typer(name="lab", help="Lab measurements: density, moduli, Poisson's ratio.", no_args_is_help=True)
console = Console()


@app.command()
def properties(
    csv_files: list[Path] = typer.Argument(..., metavar="CSV...", help="a density sheet (mass_g, water_volume_ml, "
                                           "total_volume_ml) and/or a compression sheet (diameter_mm, length_mm, "
                                           "force_n, length_change_mm, diameter_change_mm)"),
    as_json: bool = typer.Option(False, "--json", help="print JSON (SI units)"),
) -> None:
    """Density (Eq. 1), elastic modulus (Eq. 2), shear modulus (Eq. 3), Poisson's ratio (Eq. 4):
    mean, standard deviation and count over the repeats."""
    from demcal.lab.properties import properties_from_csv

    props = properties_from_csv(csv_files)
    if as_json:
        typer.echo(strict_json(props.to_dict()))
        return
    tab = RichTable(title="Intrinsic properties (mean, sd over repeats)")
    for c in ("property", "mean", "sd", "n", "unit", "equation"):
        tab.add_column(c, justify="left" if c in ("property", "unit", "equation") else "right")
    rows = (("density", props.density, 1.0, "kg/m³", "Eq. 1  ρ = M/(V1 − V0)"),
            ("elastic modulus", props.elastic_modulus, 1e-6, "MPa", "Eq. 2  E = F/(A·ε)"),
            ("shear modulus", props.shear_modulus, 1e-6, "MPa", "Eq. 3  G = E/(2(1 + μ))"),
            ("Poisson's ratio", props.poisson_ratio, 1.0, "-", "Eq. 4  μ = |ε2|/|ε1|"))
    for name, s, scale, unit, eq in rows:
        if s is not None:
            sd = f"{s.sd * scale:.3g}" if math.isfinite(s.sd) else "n/a"  # one reading: no spread
            tab.add_row(name, f"{s.mean * scale:.4g}", sd, str(s.count), unit, eq)
    console.print(tab)
    if any(s is not None and s.count < 2 for _, s, *_ in rows):
        console.print("sd n/a: one reading has no spread; repeat the measurement (the paper: 10 repeats)")
