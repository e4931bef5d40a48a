"""`demcal calibrate` and `demcal study status|report` (thin: parse, call the library, print)."""

from __future__ import annotations

import datetime as _dt
import time
from importlib import resources
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from demcal.errors import DemcalError

study_app = typer.Typer(help="Inspect and report calibration studies.", no_args_is_help=True)
DEFAULT_STUDY = "tea-quick"


def default_study_path() -> Path:
    """The shipped quick tea study (package data, so it works from any directory)."""
    return Path(str(resources.files("demcal.data").joinpath("studies").joinpath(f"{DEFAULT_STUDY}.toml")))


def calibrate(
    config: Optional[Path] = typer.Argument(None, metavar="CONFIG.toml",
                                            help="Study config TOML (default: the shipped quick tea study)."),
    study_dir: Optional[Path] = typer.Option(None, "--dir", help="Study directory (default: ./study-NAME)."),
    workers: Optional[int] = typer.Option(None, "--workers", min=1, help="Local worker processes (default: one per core)."),
    dask: Optional[str] = typer.Option(None, "--dask", help="Address of an existing Dask scheduler, e.g. tcp://HOST:8786."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars; one line per stage decision."),
) -> None:
    """Run (or resume) a calibration study (the config's strategy, then verification) and write its report."""
    from demcal.study.config import load_study_config
    from demcal.study.study import run_study

    path = config if config is not None else default_study_path()
    cfg = load_study_config(path)
    from demcal.study.study import simulation_context

    simulation_context(cfg)  # the rig is validated too before anything is printed or started
    _check_workers(workers, cfg.execution.workers, dask)
    study_dir = study_dir if study_dir is not None else Path.cwd() / f"study-{cfg.study.name}"
    from demcal.study.preflight import prepare_study

    held = prepare_study(study_dir, dask=dask, study_name=cfg.study.name)  # --dask, --dir writable, the lock, the store: before any output
    console = Console(stderr=True)
    start = time.perf_counter()
    log = (lambda message: print(message, flush=True)) if quiet else (lambda message: console.print(message, highlight=False))
    log(f"study {cfg.study.name} from {path} in {study_dir}")
    try:
        result = run_study(cfg, study_dir, workers=workers, dask=dask, progress=not quiet, log=log)
    except KeyboardInterrupt:
        console.print(f"interrupted; finished runs are kept in {study_dir / 'study.sqlite'}: "
                      "run the same command again to resume", highlight=False)
        raise typer.Exit(130) from None
    finally:
        held.release()
    from demcal.report import build_report  # the study never imports the report: the CLI builds it

    report_path = build_report(study_dir)
    elapsed = time.perf_counter() - start
    values = ", ".join(f"{k} = {v:.4g}" for k, v in result.calibrated.items())
    revised = result.revised
    log(f"calibrated ({result.strategy}{', revised after the verification, NOT verified' if revised else ''}): {values}")
    log(f"verification{' of the tested set' if revised else ''}: {verification_line(result.verification)}; "
        f"{'VERIFIED' if result.verified else 'NOT verified'}")
    again = next((d for d in result.calibration.decisions if d.what == "search again"), None) \
        if result.calibration else None
    if again is not None:
        log(f"noise check: the first {again.value} verification runs spread more than the search had measured; "
            "they went back to the search, and the set above was verified at fresh seeds after them")
    if revised:
        u = result.calibration.uncertainty
        tested = ", ".join(f"{k} = {v:.4g}" for k, v in u["tested_params"].items())
        needed = u.get("verification_runs_to_decide")
        log(f"tested set: {tested}; the revised set is predicted {u['predicted_deg']:.3f} +- {u['posterior_sd_deg']:.3f} "
            f"deg" + (f", about {needed} fresh-seed runs at it would decide its TOST" if needed else ""))
    log(f"report {report_path}; wall time {elapsed:.1f} s")


def _check_workers(option: int | None, configured: int | None, dask: str | None) -> None:
    """Far more local workers than cores is legal (a runner that waits on other machines) but each one
    is a spawned process, and a DEM run is one core each: say so before they start."""
    from demcal.errors import warn
    from demcal.study.executors import default_workers

    workers = option or configured
    cores = default_workers()
    if dask is None and workers is not None and workers > 4 * cores:
        warn(f"{workers} local worker processes on {cores} core(s): each DEM run uses one core, so they share them "
             "(and each process holds its own memory); fine for a runner that waits on other machines, else "
             f"use --workers {cores}", field="--workers" if option else "execution.workers")


def verification_line(summary: dict) -> str:
    """Both tests in one line: n, mean, 95 % CI, TOST p against the margin, the t-test's p."""
    tost, ttest = summary.get("equivalence") or {}, summary.get("test") or {}
    nan = float("nan")
    ci = tost.get("ci95") or [nan, nan]
    return (f"{summary.get('n', len(summary.get('values_deg', [])))} runs, mean {tost.get('mean', nan):.3f} deg, "
            f"95 % CI {ci[0]:.3f}..{ci[1]:.3f}; equivalence +-{summary.get('margin_deg', nan):g} deg: "
            f"{tost.get('decision', '--')} (p = {tost.get('p', nan):.3g}); t-test p = {ttest.get('p', nan):.3g}; "
            f"decided by the {summary.get('decided_by', 't-test')}")


@study_app.command("status")
def status(study_dir: Path = typer.Argument(..., help="Study directory.")) -> None:
    """Where a study stands: runs per stage and status, stage decisions, in-flight runs."""
    from demcal.study.lock import describe_lock
    from demcal.study.store import StudyStore, count_runs

    console = Console()
    with StudyStore(study_dir, read_only=True) as store:  # never writes; damage is one line
        stages = {s["name"]: s for s in store.stages()}
        runs, others = store.result_runs()  # a finished study counts its own; an earlier config's are named apart
        config = store.meta("config", {})
        state = store.meta("status", "unknown")
        order = store.meta("stages") or []
    counts = count_runs(runs)
    table = Table(title=f"study {config.get('study', {}).get('name', study_dir.name)} ({state})")
    for column in ("stage", "finished", "failed", "running", "queued", "wall time (s)", "decision"):
        table.add_column(column, justify="left" if column in ("stage", "decision") else "right")
    from demcal.study.stages import STAGES

    for stage in order or STAGES:  # the strategy's stages (older studies: the paper's)
        c = counts.get(stage, {})
        wall = sum(r.wall_time_s or 0.0 for r in runs if r.stage == stage and r.status == "finished")
        table.add_row(stage, str(c.get("finished", 0)), str(c.get("failed", 0)), str(c.get("running", 0)),
                      str(c.get("queued", 0)), f"{wall:.1f}", _stage_summary(stage, stages.get(stage)))
    console.print(table)
    failed = [r for r in runs if r.status == "failed"]
    for r in failed[:5]:
        console.print(f"[red]failed[/red] {r.stage} point {r.point} replicate {r.replicate} (seed {r.seed}): "
                      f"{(r.error or '').splitlines()[0] if r.error else ''}", highlight=False)
    earlier = [r for r in others if r.status in ("finished", "failed")]
    if earlier:
        console.print(f"{len(earlier)} finished or failed run(s) in the store are not part of this result: an earlier "
                      "config of this study asked for them (they are kept, and used again if a config asks for the "
                      "same runs)", highlight=False)
    left = [r for r in (others if others else runs) if r.status in ("queued", "running")]
    if state == "finished" and left:  # a killed run's plan, then the config changed: no process will run them
        console.print(f"{len(left)} run(s) still marked queued or running are not part of the finished study: an "
                      "interrupted earlier run planned them, and the config it resumed with no longer asks for them "
                      "(they are kept, and run again only if a config asks for them)", highlight=False)
    finished = [r.finished_at for r in runs + others if r.finished_at]
    if finished:
        last = _dt.datetime.fromtimestamp(max(finished)).strftime("%Y-%m-%d %H:%M:%S")
        console.print(f"{len(runs) + len(others)} runs in the store; last finished {last}", highlight=False)
    console.print(describe_lock(study_dir), highlight=False)


@study_app.command("report")
def report(study_dir: Path = typer.Argument(..., help="Study directory.")) -> None:
    """(Re)build report.html and the exports of a study from its store."""
    from demcal.report import build_report
    from demcal.study.store import StudyStore

    StudyStore(study_dir, read_only=True).close()  # a damaged store is one line, before anything is written
    path = build_report(study_dir)
    typer.echo(str(path))


@study_app.command("rebuild")
def rebuild(study_dir: Path = typer.Argument(..., help="Study directory."),
            force: bool = typer.Option(False, "--force", help="Rebuild even an intact store (it is kept).")) -> None:
    """Recover a damaged study store from the run folders' manifests (the damaged file is kept)."""
    from demcal.study.rebuild import rebuild_store

    for line in rebuild_store(study_dir, force=force).lines():
        typer.echo(line)


def _stage_summary(stage: str, payload: dict | None) -> str:
    """One short line per finished stage (the full reasons are in the report)."""
    if not payload:
        return "not reached"
    if stage == "screening":
        return "significant: " + ", ".join(payload.get("significant", []))
    if stage == "steepest_ascent":
        return f"least error at step {payload.get('best_step')}, box centre step {payload.get('centre_step')}"
    if stage == "box_behnken":
        fit = payload.get("analysis", {}).get("fit", {})
        return f"R2 {fit.get('r2', float('nan')):.4f}, adj R2 {fit.get('adj_r2', float('nan')):.4f}"
    if stage == "optimum":
        return ", ".join(f"{k} = {v:.4g}" for k, v in payload.get("actual", {}).items())
    if stage == "surrogate":
        result = payload.get("result") or {}
        iterations = payload.get("iterations") or [{}]
        if result:
            return (f"{result.get('stop')}: predicted {result.get('predicted_deg', float('nan')):.3f} +- "
                    f"{result.get('posterior_sd_deg', float('nan')):.3f} deg, seed sd "
                    f"{result.get('seed_sd_deg', float('nan')):.3g}, P = {result.get('probability', float('nan')):.3f}")
        last = iterations[-1]
        return f"batch {last.get('batch')}: P = {last.get('probability', float('nan')):.3f} after {last.get('runs_used')} runs"
    if stage == "initial":
        return f"{len(payload.get('runs', []))} space-filling runs"
    if stage == "verification":
        if "equivalence" in payload:
            return verification_line(payload) + ("; verified" if payload.get("verified") else "; not verified")
        test = payload.get("test", {})
        return f"mean {test.get('mean', float('nan')):.3f} deg, p = {test.get('p', float('nan')):.3g}"
    return ""

