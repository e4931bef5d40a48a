"""`demcal repose CONFIG.toml [--set k=v ...] [--seed N] [--json] [--out DIR]`."""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from demcal.errors import prepare_output_dir, strict_json
from demcal.rigs.repose_config import load_repose_config, parse_override_pairs


def repose_command(
    config: str = typer.Argument(..., help="repose-test TOML, or a built-in preset: repose-quick, repose-tiny, repose-paper"),
    set_: Optional[list[str]] = typer.Option(
        None, "--set", help="override KEY=VALUE: tea_tea_static_friction=0.9, rig.lift_speed=0.1 (repeatable)"
    ),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed >= 0 (factory placement and engine)"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON on stdout"),
    out: Optional[Path] = typer.Option(None, "--out", help="directory for result.json, pictures, VTU"),
    quiet: bool = typer.Option(False, "--quiet", help="no progress bar"),
) -> None:
    """Run the virtual cylinder-lifting repose test and measure the pile's angle."""
    from demcal.rigs.repose import run_repose_test

    cfg = load_repose_config(config, parse_override_pairs(set_))
    if out is not None:  # before the simulation: an unwritable folder must not cost a finished run
        prepare_output_dir(out, field="--out")
    _quiet_warp()
    err = Console(stderr=True)
    # Keep stdout for the result: anything the engine prints (Warp banner, module loads) goes to stderr.
    with contextlib.redirect_stdout(sys.stderr):
        if quiet:
            result = run_repose_test(cfg, seed=seed, out_dir=out)
        else:
            result = _run_with_progress(cfg, seed, out, err)
    if json_out:
        typer.echo(strict_json(result.to_dict()))  # a NaN angle is null, not invalid JSON
        return
    console = Console()
    for line in response_lines(result.to_dict()):
        console.print(line, highlight=False)
    console.print(
        f"{result.n_particles} spheres in the pile, {result.n_bodies} bodies, "
        f"{result.simulated_time_s:.3f} s simulated in {result.wall_time_s:.1f} s wall "
        f"(dt {result.dt:.3g} s, {result.step_count} steps)"
    )
    for line in measurement_notes(result):
        console.print(line, markup=False, highlight=False, soft_wrap=True)
    if out is not None:
        console.print(f"outputs in {out}")


def measurement_notes(result) -> list[str]:
    """The measurement's warnings and, for a reading with no value (NaN), the reason, pile by pile."""
    piles = result.pile_measurements or (result.measurement,)
    lines: list[str] = []
    for k, m in enumerate(piles):
        where = f"pile {k + 1}: " if len(piles) > 1 else ""
        for reading, why in m.missing_readings().items():
            lines.append(f"  no {reading}: {where}{why}")
        lines.extend(f"  warning: {where}{w}" for w in m.warnings)
    return lines


# Every reading a study may fit (runner_options.response), quietest first on the quick preset
# (docs/repose.md: run sd ~2 deg wedges, ~3 all round, 5-7 the paper's +X/+Y).
RESPONSE_LABELS = (
    ("angle_cone_deg", "whole surface: wedges about the fitted cone axis"),
    ("angle_all_round_deg", "sector envelopes all round"),
    ("angle_deg", "the paper's +X/+Y mean"),
    ("angle_level_deg", "equal-area cone of the height map"),
)


def response_lines(d: dict) -> list[str]:
    """The result's readings, one a line, under the key a study's runner_options.response names."""
    n = d.get("n_piles", 1)
    pile_sd = d.get("pile_sd_deg") or {}
    head = f"repose angles (means over {n} piles, +- sd between them)" if n > 1 else "repose angles"
    lines = [f"[bold]{head}[/bold]"]
    for key, label in RESPONSE_LABELS:
        value = d.get(key)
        text = "n/a (no flank measured)" if value is None else f"{value:6.2f}°"
        sd = pile_sd.get(key)
        if value is not None and sd is not None:
            text += f" +- {sd:.2f}°"
        if key == "angle_deg" and value is not None:
            xs = [d.get(k) for k in ("angle_x_deg", "angle_y_deg")]
            text += " (+X {}, +Y {})".format(*("n/a" if x is None else f"{x:.2f}°" for x in xs))
        lines.append(f"  {key:<20} {text}  {label}")
    return lines


def _quiet_warp() -> None:
    """Warp prints its banner and module loads on stdout; --json needs stdout clean."""
    try:
        import warp

        warp.config.quiet = True
    except ImportError:  # pragma: no cover - warp is a dependency
        pass


def _run_with_progress(cfg, seed, out, console):
    from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

    from demcal.rigs.repose import run_repose_test

    columns = (
        TextColumn("[bold]{task.fields[phase]:<7}"),
        BarColumn(),
        TextColumn("t = {task.completed:.3f} / ~{task.total:.2f} s simulated"),
        TextColumn("{task.fields[spheres]} spheres"),
        TimeElapsedColumn(),
        TextColumn("ETA"),
        TimeRemainingColumn(),
    )
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("repose", total=1.0, phase="setup", spheres=0)

        def on_progress(p) -> None:
            bar.update(task, completed=p.simulated_time_s, total=p.estimated_total_s, phase=p.phase, spheres=p.n_spheres)

        return run_repose_test(cfg, seed=seed, out_dir=out, progress=on_progress)
