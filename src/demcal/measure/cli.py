"""`demcal measure ...` commands and the `demcal lab repose-photo` command function (thin)."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Optional

import typer

from demcal.errors import DemcalError, prepare_output_file, strict_json, warn
from demcal.measure.repose import DEFAULT_N_SECTORS

app = typer.Typer(name="measure", help="Measure piles: repose angle from particle files.",
                  no_args_is_help=True)


def _check_pictures(**paths: Optional[Path]) -> None:
    """Picture paths writable (folder created) before the measurement is made."""
    for option, path in paths.items():
        if path is not None:
            prepare_output_file(path, field="--" + option.replace("_", "-"), suffixes=(".png",))


def _fmt(value: float, digits: int = 2) -> str:
    return f"{value:.{digits}f}" if value is not None and math.isfinite(value) else "n/a"


@app.command("repose")
def repose(
    file: Path = typer.Argument(..., help="pile file: .csv with columns x, y, z, radius (m), or .npz "
                                          "with positions (N,3) and radii (N,)"),
    json_output: bool = typer.Option(False, "--json", help="print the measurement as JSON"),
    sectors: int = typer.Option(DEFAULT_N_SECTORS, "--sectors", min=4, max=3600, help="number of azimuthal sectors for the all-round angle"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="write a side-view PNG (envelopes, lines, angles)"),
    height_map: Optional[Path] = typer.Option(None, "--height-map", help="write a top-view height-map PNG"),
    plate_z: float = typer.Option(0.0, "--plate-z", help="height of the plate surface (m)"),
) -> None:
    """Measure the repose angle of a pile from its final particle positions and radii."""
    from demcal.measure.io import read_pile
    from demcal.measure.repose import measure_repose_angle

    _check_pictures(plot=plot, height_map=height_map)
    positions, radii = read_pile(file)
    m = measure_repose_angle(positions, radii, plate_z=plate_z, n_sectors=sectors)
    if plot is not None:
        from demcal.measure.plots import plot_side_view

        plot_side_view(m, plot, positions, radii, title=file.name)
    if height_map is not None:
        from demcal.measure.plots import plot_height_map

        plot_height_map(m, height_map, title=f"{file.name}: height map")
    if json_output:
        typer.echo(strict_json(m.to_dict()))
        return
    d = m.directions
    typer.echo(f"repose angle {_fmt(m.angle_deg)} deg (mean of +X {_fmt(m.angle_x_deg)} and +Y {_fmt(m.angle_y_deg)})")
    typer.echo(f"  -X {_fmt(m.angle_minus_x_deg)}, -Y {_fmt(m.angle_minus_y_deg)} deg")
    typer.echo(f"  all round ({sectors} sectors): mean {_fmt(m.all_round_mean_deg)}, sd {_fmt(m.all_round_sd_deg)}, "
               f"min {_fmt(m.all_round_min_deg)}, max {_fmt(m.all_round_max_deg)} deg")
    typer.echo("  fit R2: " + ", ".join(f"{k.upper()} {_fmt(v.r2, 3)} ({v.n_points} pts)" for k, v in d.items()))
    typer.echo(f"  centre ({m.centre[0] * 1e3:.2f}, {m.centre[1] * 1e3:.2f}) mm, pile height "
               f"{m.pile_height_m * 1e3:.2f} mm, {m.n_particles} particles ({m.n_strays} strays ignored)")
    for reading, why in m.missing_readings().items():
        typer.echo(f"  no {reading}: {why}")
    for warning in m.warnings:
        typer.echo(f"  warning: {warning}")


def repose_photo(
    image: Path = typer.Argument(..., help="side photo of the pile (PNG, JPEG, TIFF)"),
    json_output: bool = typer.Option(False, "--json", help="print the measurement as JSON"),
    pile: str = typer.Option("auto", "--pile", help="pile shade against the background: auto, dark or light"),
    base_row: Optional[float] = typer.Option(None, "--base-row", help="pixel row of the plate surface "
                                                                       "(default: found from the pile)"),
    metres_per_pixel: Optional[float] = typer.Option(None, "--metres-per-pixel",
                                                     help="scale, only for the reported pile size"),
    plot: Optional[Path] = typer.Option(None, "--plot", help="write a PNG of the photo with edge, lines, angles"),
) -> None:
    """Measure the repose angle from a side photo of a physical pile (left and right flanks)."""
    from demcal.measure.photo import measure_repose_photo

    shades = {"auto": None, "dark": True, "light": False}
    if pile not in shades:
        raise DemcalError(f"must be auto, dark or light, got {pile!r}", field="--pile")
    _check_pictures(plot=plot)
    m = measure_repose_photo(image, pile_is_dark=shades[pile], base_row=base_row, metres_per_pixel=metres_per_pixel)
    if not math.isfinite(m.angle_deg):
        others = "; ".join(m.warnings) or "no flank could be fitted"
        raise DemcalError(f"no repose angle from {image}: {others}", field="image")
    for note in m.warnings:
        warn(note, field="image")
    if plot is not None:
        from demcal.measure.plots import plot_photo_measurement

        plot_photo_measurement(m, image, plot)
    if json_output:
        typer.echo(strict_json(m.to_dict()))
        return
    typer.echo(f"repose angle {_fmt(m.angle_deg)} deg (left {_fmt(m.angle_left_deg)}, right {_fmt(m.angle_right_deg)})")
    typer.echo(f"  fit R2: left {_fmt(m.left.r2, 3)} ({m.left.n_points} px), right {_fmt(m.right.r2, 3)} "
               f"({m.right.n_points} px); pile {'dark' if m.pile_is_dark else 'light'} on background, "
               f"{m.pile_height_px:.0f} px high, {m.pile_width_px:.0f} px wide")
