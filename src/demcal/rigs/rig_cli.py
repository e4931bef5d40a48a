"""`demcal rig list` and `demcal rig run RIG [CONFIG] [--set k=v ...] [--seed N] [--json] [--out DIR]`.

Any registered rig (demcal.rigs.registry: demcal's own and those of installed packages) runs
the same way; `demcal repose` stays the repose test's own command (with its progress bar).
"""

from __future__ import annotations

import contextlib
import sys
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from demcal.errors import DemcalError, prepare_output_dir, strict_json
from demcal.rigs.cli import _quiet_warp

rig_app = typer.Typer(help="Virtual test benches (rigs): list them, run one.", no_args_is_help=True)


@rig_app.command("list")
def list_rigs(json_out: bool = typer.Option(False, "--json", help="print as JSON")) -> None:
    """The installed rigs, their presets and the responses they measure."""
    from demcal.rigs.registry import get_rig, rig_names

    rows = []
    for name in rig_names():
        rig = get_rig(name)
        rows.append({"name": name, "description": rig.description, "presets": sorted(rig.presets),
                     "responses": {k: unit for k, (unit, _) in rig.responses.items()},
                     "default_response": rig.default_response})
    if json_out:
        typer.echo(strict_json(rows))
        return
    table = Table("rig", "what it measures", "presets", "responses (default first)")
    for row in rows:
        responses = [row["default_response"]] + [r for r in row["responses"] if r != row["default_response"]]
        table.add_row(row["name"], row["description"], ", ".join(row["presets"]) or "--", ", ".join(responses))
    Console().print(table)


@rig_app.command("run")
def run_rig(
    rig: str = typer.Argument(..., help="a rig's name (demcal rig list) or one of its presets"),
    config: Optional[str] = typer.Argument(None, help="the rig's TOML (default: the preset, or the rig's defaults)"),
    set_: Optional[list[str]] = typer.Option(None, "--set", help="override KEY=VALUE: tea_pvc_static_friction=0.5, "
                                             "tilt.rate_deg_s=5 (repeatable)"),
    seed: int = typer.Option(0, "--seed", min=0, help="random seed >= 0"),
    json_out: bool = typer.Option(False, "--json", help="print the result as JSON on stdout"),
    out: Optional[Path] = typer.Option(None, "--out", help="directory for result.json and the rig's files"),
) -> None:
    """Run one virtual test of a registered rig and print the responses it measured."""
    from demcal.rigs import registry
    from demcal.rigs.config_io import parse_override_pairs

    if rig not in registry.rig_names() and registry.preset_owner(rig) is None:
        raise DemcalError(f"no rig or preset named {rig!r}; rigs: {', '.join(registry.rig_names())}; presets: "
                          f"{', '.join(sorted(registry.presets()))}", field="RIG")
    bench, reference = registry.resolve(rig)
    cfg = bench.load_config(config if config is not None else reference, parse_override_pairs(set_))
    if out is not None:  # before the simulation: an unwritable folder must not cost a finished run
        prepare_output_dir(out, field="--out")
    _quiet_warp()
    with contextlib.redirect_stdout(sys.stderr):  # stdout is for the result
        result = bench.run(cfg, None, seed, out)
    if json_out:
        typer.echo(strict_json(result.to_dict()))
        return
    console = Console()
    for name, r in result.responses.items():
        console.print(f"{name:<22} {r.value:10.4g} {r.unit}")
    why = result.record.get("why_no_angle")
    if why:
        console.print(f"[yellow]no angle: {why}[/yellow]")
    console.print(f"{bench.name}: " + ", ".join(f"{k} {v}" for k, v in result.counts.items())
                  + f"; {result.timings.get('simulated_time_s', 0):.3g} s simulated in "
                  f"{result.timings.get('wall_time_s', 0):.1f} s wall")
    if out is not None:
        console.print(f"outputs in {out}")

