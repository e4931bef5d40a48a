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
    d = result.to_dict()

    def f(key: str) -> str:
        return "n/a" if d.get(key) is None else f"{d[key]:.2f}°"

    piles = f" (means over {d['n_piles']} piles)" if d["n_piles"] > 1 else ""
    console.print(
        f"[bold]repose angle {f('angle_deg')}[/bold] (+X {f('angle_x_deg')}, +Y {f('angle_y_deg')}); "
        f"all round {f('angle_all_round_deg')}; whole surface {f('angle_cone_deg')}{piles}"
    )
    console.print(
        f"{result.n_particles} spheres in the pile, {result.n_bodies} bodies, "
        f"{result.simulated_time_s:.3f} s simulated in {result.wall_time_s:.1f} s wall "
        f"(dt {result.dt:.3g} s, {result.step_count} steps)"
    )
    if out is not None:
        console.print(f"outputs in {out}")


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
