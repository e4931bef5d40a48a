"""The study core: one study directory, its store, its executor, and `evaluate(stage, points)`.

A strategy asks the core for runs; the core turns design points into runs with stable seeds
(`derive_seed(study.seed, stage, point, replicate)`), reuses every run the store already has
finished, sends the rest to the executor, writes each result in one transaction, and returns
typed `PointResult`s. A resumed study therefore repeats no finished run.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, Iterable, Sequence

from demcal.errors import DemcalError
from demcal.study.config import StudyConfig, config_hash
from demcal.study.context import simulation_context
from demcal.study.executors import Executor
from demcal.study.manifest import write_run_manifest
from demcal.study.records import DesignPoint, PointResult, RunResult, jsonable
from demcal.study.runners import RunOutcome, RunTask
from demcal.study.stages import Decision, derive_seed, param_hash, run_identity
from demcal.study.store import RunRecord, StudyStore

Log = Callable[[str], None]


class StudyStopped(DemcalError):
    """The study cannot go on (runs failed and on_failure = 'stop', or too few results)."""


class NullProgress:
    def start_stage(self, stage: str, total: int, done: int) -> None: ...

    def advance(self, stage: str) -> None: ...

    def end_stage(self, stage: str) -> None: ...

    def close(self) -> None: ...


class RichProgress:
    """One rich progress bar per stage: runs done / total, elapsed, ETA."""

    def __init__(self, console=None):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self._progress = Progress(TextColumn("[bold]{task.description:<16}"), BarColumn(), MofNCompleteColumn(),
                                  TextColumn("runs"), TimeElapsedColumn(), TextColumn("ETA"), TimeRemainingColumn(),
                                  console=console, transient=False)
        self._tasks: dict[str, Any] = {}
        self._progress.start()

    def start_stage(self, stage: str, total: int, done: int) -> None:
        if stage in self._tasks:
            self._progress.update(self._tasks[stage], total=total, completed=done)
        else:
            self._tasks[stage] = self._progress.add_task(stage, total=total, completed=done)

    def advance(self, stage: str) -> None:
        self._progress.advance(self._tasks[stage])

    def end_stage(self, stage: str) -> None:
        pass

    def close(self) -> None:
        self._progress.stop()


class StudyCore:
    """The store, the executor and the seeds of one study directory."""

    def __init__(self, cfg: StudyConfig, study_dir: str | Path, executor: Executor, *, progress=None,
                 log: Log | None = None):
        self.cfg = cfg
        self.dir = Path(study_dir)
        # the rig config is validated here, before the store (or any run) exists
        self.runner_options, context = simulation_context(cfg)
        self.context_hash = config_hash(context)
        self.store = StudyStore(self.dir)
        self.executor = executor
        self.progress = progress or NullProgress()
        self.log = log or (lambda message: None)
        self.target = cfg.target_deg
        self._stage_runs: dict[str, set[tuple[int, int]]] = {}
        self.used_run_ids: set[str] = set()  # every run this study asked for (status counts these)

    # --- runs ------------------------------------------------------------------------------

    def seed(self, stage: str, point: int, replicate: int) -> int:
        return derive_seed(self.cfg.study.seed, stage, point, replicate)

    def _identity(self, stage: str, point: int, replicate: int, params: dict[str, float], seed: int) -> str:
        return run_identity(self.context_hash, stage, point, replicate, params, seed)

    def _tasks(self, stage: str, points: Sequence[DesignPoint], seeds: dict[tuple[int, int], int]) -> tuple[list[RunTask], int]:
        tasks, done = [], 0
        for spec in points:
            for replicate in range(spec.replicates):
                seed = seeds[(spec.point, replicate)]
                run_id = self._identity(stage, spec.point, replicate, spec.params, seed)
                record = self.store.get_run(run_id)
                if record is not None and record.status == "finished":
                    done += 1
                    continue
                out_dir = self.dir / "runs" / stage / f"p{spec.point:03d}-r{replicate}-{run_id[:8]}"
                self.store.mark_queued(run_id, stage=stage, point=spec.point, replicate=replicate,
                                       param_hash=param_hash(spec.params), params=spec.params, seed=seed,
                                       out_dir=str(out_dir.relative_to(self.dir)))
                tasks.append(RunTask(run_id=run_id, stage=stage, point=spec.point, replicate=replicate,
                                     params=dict(spec.params), seed=seed, out_dir=str(out_dir.resolve()),
                                     runner=self.cfg.runner, runner_options=self.runner_options))
        return tasks, done

    def evaluate(self, stage: str, points: Sequence[DesignPoint], *,
                 seeds: dict[tuple[int, int], int] | None = None, check_failures: bool = True) -> list[PointResult]:
        """Run the design points of `stage` that the store has not finished; return every point's
        runs (finished, failed) as typed results, in the order given.

        `seeds` maps (point, replicate) to a seed (default: derived from the study seed and the
        run's place). With execution.on_failure = 'stop' a failed run stops the study here.
        """
        seeds = dict(seeds or {})
        for spec in points:
            for replicate in range(spec.replicates):
                seeds.setdefault((spec.point, replicate), self.seed(stage, spec.point, replicate))
        tasks, done = self._tasks(stage, points, seeds)
        keys = self._stage_runs.setdefault(stage, set())
        keys.update((spec.point, r) for spec in points for r in range(spec.replicates))
        self.progress.start_stage(stage, len(keys), len(keys) - len(tasks))

        def on_start(task: RunTask) -> None:
            self.store.mark_running(task.run_id)

        def on_done(task: RunTask, outcome: RunOutcome) -> None:
            if outcome.ok:
                write_run_manifest(task, outcome, context_hash=self.context_hash)  # the store's backup (rebuild)
                self.store.record_finished(task.run_id, result=outcome.result, started_at=outcome.started_at,
                                           finished_at=outcome.finished_at, wall_time_s=outcome.wall_time_s,
                                           engine_version=outcome.engine_version, host=outcome.host)
            else:
                self.store.record_failed(task.run_id, error=outcome.error, started_at=outcome.started_at,
                                         finished_at=outcome.finished_at, host=outcome.host,
                                         executions=0 if outcome.lost else 1)
            self.progress.advance(stage)

        if tasks:
            self.executor.run_batch(tasks, on_start, on_done)
        self.progress.end_stage(stage)
        results = [self._point_result(stage, spec, seeds) for spec in points]
        self.used_run_ids.update(run.run_id for result in results for run in result.runs)
        if check_failures:
            self._check_failures(stage, results)
        return results

    def _point_result(self, stage: str, spec: DesignPoint, seeds: dict[tuple[int, int], int]) -> PointResult:
        runs = []
        for replicate in range(spec.replicates):
            seed = seeds[(spec.point, replicate)]
            run_id = self._identity(stage, spec.point, replicate, spec.params, seed)
            runs.append(_run_result(self.store.get_run(run_id), run_id, stage, spec, replicate, seed))
        return PointResult(spec.point, dict(spec.params), tuple(runs))

    def _check_failures(self, stage: str, results: Iterable[PointResult]) -> None:
        failures = [f"point {r.point} replicate {run.replicate}: {(run.error or 'not run').splitlines()[0]}"
                    for r in results for run in r.runs if not run.finished]
        if failures and self.cfg.execution.on_failure == "stop":
            raise StudyStopped(
                f"{len(failures)} run(s) of stage {stage} failed, first: {failures[0]}; see `demcal study status "
                f"{self.dir}`, fix the cause and run the same command again to resume (finished runs are kept), "
                "or set execution.on_failure = 'continue'", field=f"stage.{stage}")
        for line in failures:
            self.log(f"{stage}: {line} -- continuing without it (execution.on_failure = 'continue')")

    def stored_runs(self, stage: str) -> list[RunRecord]:
        """The runs the store holds for a stage (what a resumed strategy planned before)."""
        return [r for r in self.store.runs(stage) if r.param_hash]

    def seeds_used(self, *, except_stage: str | None = None) -> set[int]:
        return {r.seed for r in self.store.runs() if r.stage != except_stage}

    # --- stage records -----------------------------------------------------------------------

    def save_stage(self, stage: str, payload: dict[str, Any], decisions: Sequence[Decision] = (),
                   status: str = "done") -> None:
        """Store a stage's JSON payload (its table, analysis, decisions) for the report and status."""
        order = list(self.store.meta("stages", []) or [])
        position = order.index(stage) if stage in order else len(order)
        self.store.save_stage(stage, position, status,
                              jsonable({**payload, "decisions": [d.to_dict() for d in decisions]}))


def _run_result(record: RunRecord | None, run_id: str, stage: str, spec: DesignPoint, replicate: int,
                seed: int) -> RunResult:
    if record is None:
        return RunResult(run_id, stage, spec.point, replicate, dict(spec.params), seed, "not run", None, "not run")
    finished = record.status == "finished" and record.result is not None
    angle = float(record.result["angle_deg"]) if finished else None
    pictures = tuple(str(Path(record.out_dir) / name) for name in (record.result or {}).get("pictures", [])) \
        if record.out_dir else ()
    return RunResult(run_id, stage, spec.point, replicate, dict(spec.params), seed, record.status, angle,
                     record.error, record.out_dir, pictures, record.wall_time_s)
