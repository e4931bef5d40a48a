"""The calibration study: screening -> steepest ascent -> Box-Behnken -> optimum -> verification.

`run_study(cfg, study_dir, ...)` runs the seed paper's sections 3.1-3.4 for the material the
config describes. Every run is keyed by (simulation context, stage, point, replicate,
parameters, seed) in the study store, so running the same command again resumes: finished runs
are reused, unfinished ones are queued again. The stage analyses are recomputed from the stored
runs each time (cheap), so the final result of a resumed study equals that of an uninterrupted one.
"""

from __future__ import annotations

import copy
import json
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from demcal.errors import DemcalError
from demcal.study.config import DEFAULT_RUNNER, StudyConfig, config_hash, physical_limits
from demcal.study.executors import Executor, make_executor
from demcal.study.stages import (
    STAGES,
    AscentPlan,
    Decision,
    FactorEffect,
    box_levels,
    choose_ascent_step,
    derive_seed,
    param_hash,
    plan_ascent,
    response_design_kind,
    run_identity,
    select_significant,
)
from demcal.study.manifest import write_run_manifest
from demcal.study.store import StudyStore

Log = Callable[[str], None]


@dataclass(frozen=True)
class PointSpec:
    """One design point of a stage: its parameters and how many replicates it gets."""

    point: int
    params: dict[str, float]
    replicates: int


@dataclass(frozen=True)
class StudyResult:
    study_dir: Path
    calibrated: dict[str, float]
    significant: tuple[str, ...]
    verification: dict[str, Any]
    stages: tuple[dict[str, Any], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"study_dir": str(self.study_dir), "calibrated": self.calibrated,
                "significant": list(self.significant), "verification": self.verification}


class StudyStopped(DemcalError):
    """The study cannot go on (runs failed and on_failure = 'stop', or too few results)."""


class _NullProgress:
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


def simulation_context(cfg: StudyConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """(runner options actually passed, the context whose hash is part of every run id)."""
    options = dict(cfg.runner_options)
    if cfg.runner == DEFAULT_RUNNER:
        options = {**options, "rig": effective_rig(cfg)}
    context = {"runner": cfg.runner, "runner_options": options}
    return options, context


def effective_rig(cfg: StudyConfig) -> dict[str, Any]:
    """The repose config as a full dict: the rig's file or inline table + the study's
    materials and templates; validated by the rig's own loader (errors name `rig.*`)."""
    from demcal.rigs import repose_config as rc

    def load(reference: str) -> dict[str, Any]:
        path = cfg.resolve_path(reference)
        return rc.load_repose_config(path if path.exists() else reference).to_toml_dict()

    try:
        if isinstance(cfg.rig, str):
            base = load(cfg.rig)
        else:
            inline = dict(cfg.rig or {})
            reference = inline.pop("base", None)
            # an inline table on top of a preset or file: `[rig] base = "repose-quick"` + changed keys
            base = rc.repose_config_from_dict(rc.deep_merge(copy.deepcopy(load(reference)), inline) if reference else inline).to_toml_dict()
        merged = _merge_study_into_rig(base, cfg)
        return rc.repose_config_from_dict(merged).to_toml_dict()
    except DemcalError as exc:
        raise DemcalError(str(exc).removeprefix(f"{exc.field}: ") if exc.field else str(exc),
                          field=f"rig.{exc.field}" if exc.field else "rig") from None
    except OSError as exc:
        raise DemcalError(f"cannot read the rig config ({exc}); give an existing repose TOML, a preset name "
                          "or an inline [rig] table", field="rig") from None


def rig_materials(rig: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Intrinsic parameters as the rig config holds them (when the study gives none)."""
    return {name: {"density_kg_m3": float(m["density"]), "shear_modulus_pa": float(m["shear_modulus"]),
                   "poisson_ratio": float(m["poisson_ratio"])} for name, m in rig.get("materials", {}).items()}


def _merge_study_into_rig(base: dict[str, Any], cfg: StudyConfig) -> dict[str, Any]:
    merged = json.loads(json.dumps(base))
    for name, material in resolved_materials(cfg).items():
        if name in merged.get("materials", {}):
            merged["materials"][name].update({"density": material["density_kg_m3"],
                                              "shear_modulus": material["shear_modulus_pa"],
                                              "poisson_ratio": material["poisson_ratio"]})
    if cfg.templates:
        merged.setdefault("particles", {})["kind"] = "templates"
        merged["particles"]["templates"] = [
            {"name": t.name, "mass_rate": t.mass_rate_kg_s, **({"file": str(cfg.resolve_path(t.file))} if t.file else {})}
            for t in cfg.templates]
    return merged


def resolved_materials(cfg: StudyConfig) -> dict[str, dict[str, float]]:
    """Intrinsic parameters per material, from the config or its `demcal lab` result file."""
    out: dict[str, dict[str, float]] = {}
    for name, material in cfg.materials.items():
        values = {"density_kg_m3": material.density_kg_m3, "shear_modulus_pa": material.shear_modulus_pa,
                  "poisson_ratio": material.poisson_ratio}
        if material.lab_result is not None:
            values.update({k: v for k, v in read_lab_result(cfg.resolve_path(material.lab_result),
                                                              field=f"materials.{name}.lab_result").items()
                           if values.get(k) is None})
        out[name] = {k: float(v) for k, v in values.items()}
    return out


_LAB_KEYS = {
    "density_kg_m3": ("density_kg_m3", "density", "true_density_kg_m3"),
    "shear_modulus_pa": ("shear_modulus_pa", "shear_modulus"),
    "poisson_ratio": ("poisson_ratio", "poissons_ratio"),
}


def read_lab_result(path: Path, field: str) -> dict[str, float]:
    """Read the JSON `demcal lab --json` writes (values or {mean, sd, n} objects; any nesting)."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DemcalError(f"{path} is not JSON ({exc}); give the file `demcal lab --json` wrote", field=field) from None
    flat: dict[str, Any] = {}

    def walk(node: Any, key: str = "") -> None:
        if isinstance(node, dict):
            if "mean" in node and key:
                flat[key] = node["mean"]
            for k, v in node.items():
                walk(v, k)
        elif isinstance(node, (int, float)) and key:
            flat.setdefault(key, node)

    walk(data)
    out: dict[str, float] = {}
    for target, names in _LAB_KEYS.items():
        for name in names:
            if name in flat:
                out[target] = float(flat[name])
                break
        else:
            raise DemcalError(f"{path} has no {target} (looked for {', '.join(names)}); run `demcal lab` on the "
                              "readings or give the value in the config", field=field)
    return out


class Study:
    """One study directory + its config + an executor."""

    def __init__(self, cfg: StudyConfig, study_dir: str | Path, executor: Executor, *, progress=None,
                 log: Log | None = None):
        self.cfg = cfg
        self.dir = Path(study_dir)
        # the rig config is validated here, before the store (or any run) exists
        self.runner_options, context = simulation_context(cfg)
        self.context_hash = config_hash(context)
        self.store = StudyStore(self.dir)
        self.executor = executor
        self.progress = progress or _NullProgress()
        self.log = log or (lambda message: None)
        self.target = cfg.target_deg

    # --- plumbing -------------------------------------------------------------------------

    def _tasks(self, stage: str, points: list[PointSpec]) -> tuple[list[dict[str, Any]], int]:
        tasks, done = [], 0
        for spec in points:
            for replicate in range(spec.replicates):
                seed = derive_seed(self.cfg.study.seed, stage, spec.point, replicate)
                run_id = run_identity(self.context_hash, stage, spec.point, replicate, spec.params, seed)
                record = self.store.get_run(run_id)
                if record is not None and record.status == "finished":
                    done += 1
                    continue
                out_dir = self.dir / "runs" / stage / f"p{spec.point:03d}-r{replicate}-{run_id[:8]}"
                self.store.mark_queued(run_id, stage=stage, point=spec.point, replicate=replicate,
                                       param_hash=param_hash(spec.params), params=spec.params, seed=seed,
                                       out_dir=str(out_dir.relative_to(self.dir)))
                tasks.append({"run_id": run_id, "stage": stage, "point": spec.point, "replicate": replicate,
                              "params": spec.params, "seed": seed, "out_dir": str(out_dir.resolve()),
                              "runner": self.cfg.runner, "runner_options": self.runner_options})
        return tasks, done

    def _execute(self, stage: str, points: list[PointSpec]) -> dict[int, list[float]]:
        """Run what the store does not have yet; return point -> angles of its finished runs."""
        tasks, done = self._tasks(stage, points)
        total = sum(spec.replicates for spec in points)
        self.progress.start_stage(stage, total, done)

        def on_start(task: dict[str, Any]) -> None:
            self.store.mark_running(task["run_id"])

        def on_done(task: dict[str, Any], outcome: dict[str, Any]) -> None:
            if outcome["ok"]:
                write_run_manifest(task, outcome, context_hash=self.context_hash)  # the store's backup (rebuild)
                self.store.record_finished(task["run_id"], result=outcome["result"], started_at=outcome["started_at"],
                                           finished_at=outcome["finished_at"], wall_time_s=outcome["wall_time_s"],
                                           engine_version=outcome["engine_version"], host=outcome["host"])
            else:
                self.store.record_failed(task["run_id"], error=outcome["error"], started_at=outcome["started_at"],
                                         finished_at=outcome["finished_at"], host=outcome["host"],
                                         executions=0 if outcome.get("lost") else 1)
            self.progress.advance(stage)

        if tasks:
            self.executor.run_batch(tasks, on_start, on_done)
        self.progress.end_stage(stage)
        return self._collect(stage, points)

    def _collect(self, stage: str, points: list[PointSpec]) -> dict[int, list[float]]:
        angles: dict[int, list[float]] = {}
        failures: list[str] = []
        for spec in points:
            for replicate in range(spec.replicates):
                seed = derive_seed(self.cfg.study.seed, stage, spec.point, replicate)
                record = self.store.get_run(run_identity(self.context_hash, stage, spec.point, replicate, spec.params, seed))
                if record is not None and record.status == "finished":
                    angles.setdefault(spec.point, []).append(float(record.result["angle_deg"]))
                else:
                    error = (record.error or "not run") if record else "not run"
                    failures.append(f"point {spec.point} replicate {replicate}: {error.splitlines()[0]}")
        if failures and self.cfg.execution.on_failure == "stop":
            raise StudyStopped(
                f"{len(failures)} run(s) of stage {stage} failed, first: {failures[0]}; see `demcal study status "
                f"{self.dir}`, fix the cause and run the same command again to resume (finished runs are kept), "
                "or set execution.on_failure = 'continue'", field=f"stage.{stage}")
        for line in failures:
            self.log(f"{stage}: {line} -- continuing without it (execution.on_failure = 'continue')")
        return angles

    def _run_rows(self, stage: str, points: list[PointSpec], extra: Callable[[PointSpec], dict[str, Any]] | None = None) -> list[dict[str, Any]]:
        rows = []
        for spec in points:
            records = []
            for replicate in range(spec.replicates):
                seed = derive_seed(self.cfg.study.seed, stage, spec.point, replicate)
                records.append(self.store.get_run(run_identity(self.context_hash, stage, spec.point, replicate, spec.params, seed)))
            angles = [float(r.result["angle_deg"]) for r in records if r and r.status == "finished"]
            row = {"point": spec.point, "params": spec.params,
                   "angles_deg": angles, "angle_deg": float(np.mean(angles)) if angles else None,
                   "run_ids": [r.run_id for r in records if r], "seeds": [r.seed for r in records if r],
                   "status": [r.status for r in records if r],
                   "pictures": [str(Path(r.out_dir) / name) for r in records if r and r.result
                                for name in r.result.get("pictures", [])]}
            if extra:
                row.update(extra(spec))
            rows.append(row)
        return rows

    def _save(self, stage: str, payload: dict[str, Any]) -> None:
        self.store.save_stage(stage, STAGES.index(stage), "done", payload)

    # --- the stages -----------------------------------------------------------------------------

    def run(self) -> StudyResult:
        from demcal.doe import Factor

        cfg = self.cfg
        self.store.set_meta("config", {**cfg.to_toml_dict(), "base_dir": cfg.base_dir})
        self.store.set_meta("context_hash", self.context_hash)
        materials = resolved_materials(cfg)
        if not materials and "rig" in self.runner_options:
            materials = rig_materials(self.runner_options["rig"])
        self.store.set_meta("materials", materials)
        self.store.set_meta("target", {"angle_deg": cfg.target.value_deg, "replicates_deg": cfg.target.replicates_deg,
                                       "optimum_target_deg": self.target})
        self.store.set_meta("executor", self.executor.description)
        started = self.store.meta("started_at") or time.time()
        self.store.set_meta("started_at", started)
        self.store.set_meta("status", "running")
        factors = {f.name: Factor(f.name, f.low, f.high, cfg.factor_code(f.name)) for f in cfg.factors}

        significant, effects = self._screening(factors)
        plan, centre_step = self._steepest_ascent(significant, effects)
        surface, box = self._response_surface(plan, centre_step, factors)
        optimum = self._optimum(surface, box, plan)
        verification = self._verification(optimum)

        calibrated = {name: {**plan.fixed, **optimum}[name] for name in cfg.factor_names}
        result = StudyResult(self.dir, calibrated, tuple(significant), verification, tuple(self.store.stages()))
        self.store.set_meta("calibrated", calibrated)
        self.store.set_meta("status", "finished")
        self.store.set_meta("finished_at", time.time())
        (self.dir / "result.json").write_text(json.dumps(result.to_dict(), indent=2, sort_keys=True) + "\n")
        return result

    def _screening(self, factors: dict[str, Any]) -> tuple[list[str], dict[str, float]]:
        from demcal.doe import analyze_screening, plackett_burman

        cfg = self.cfg
        design = plackett_burman(list(factors.values()), n_runs=cfg.screening.runs)
        points = [PointSpec(i + 1, {name: float(design.actual[i, j]) for j, name in enumerate(factors)},
                            cfg.study.replicates_per_point) for i in range(design.n_runs)]
        angles = self._execute("screening", points)
        missing = [p.point for p in points if p.point not in angles]
        extra_decisions: list[Decision] = []
        if not missing:
            response = np.array([np.mean(angles[p.point]) for p in points])
            screening = analyze_screening(design, response)
        else:
            # on_failure = 'continue': a main-effects least-squares fit on the runs that have a result
            used = [i for i, p in enumerate(points) if p.point in angles]
            if len(used) < len(factors) + 2:
                raise StudyStopped(f"only {len(used)} of {len(points)} screening runs have a result; the screening needs "
                                   f"at least {len(factors) + 2}; fix the failures and run the same command again",
                                   field="stage.screening")
            response = np.array([np.mean(angles[points[i].point]) for i in used])
            screening = analyze_screening(np.asarray(design.coded)[used], response,
                                          factor_names=[f.label for f in factors.values()])
            extra_decisions.append(Decision("runs used in the screening", len(used),
                                            f"points {missing} failed; main effects fitted on the other {len(used)} runs "
                                            "(no longer an orthogonal design: effects may be correlated)"))
        label_to_name = {factors[name].label: name for name in factors}
        effects = [FactorEffect(label_to_name[r.factor], r.effect, r.contribution_pct, r.p) for r in screening.rows]
        significant, decision = select_significant(
            effects, selection=cfg.screening.selection, alpha=cfg.screening.alpha, top_k=cfg.screening.top_k,
            max_significant=cfg.screening.max_significant, fallback_top_k=cfg.screening.fallback_top_k,
            override=cfg.screening.significant, min_significant=cfg.screening.min_significant)
        significant = [n for n in cfg.factor_names if n in significant]  # table order; the ranking is in the reason
        self.log(f"screening: significant {', '.join(significant)} -- {decision.reason}")
        coded_by_point = {i + 1: {factors[n].label: float(design.coded[i, j]) for j, n in enumerate(factors)}
                          for i in range(design.n_runs)}
        self._save("screening", {
            "design": "plackett_burman", "n_runs": design.n_runs,
            "factors": {n: {"code": f.label, "low": f.low, "high": f.high} for n, f in factors.items()},
            "runs": self._run_rows("screening", points, lambda s: {"coded": coded_by_point[s.point]}),
            "analysis": {**screening.to_dict(), "label_to_name": label_to_name},
            "decisions": [d.to_dict() for d in (*extra_decisions, decision)], "significant": significant})
        return significant, {e.name: e.effect for e in effects}

    def _steepest_ascent(self, significant: list[str], effects: dict[str, float]) -> tuple[AscentPlan, int]:
        from demcal.doe import relative_error_percent

        cfg, sa = self.cfg, self.cfg.steepest_ascent
        ranges = {f.name: (f.low, f.high) for f in cfg.factors}
        plan, decisions = plan_ascent(significant, effects, ranges, cfg.middle_levels(), sa.steps, sa.step_sizes,
                                      sa.start, sa.path)
        planned = list(range(1, sa.steps + 1))
        steps = list(planned)
        while True:
            points = [PointSpec(j, plan.point(j), cfg.study.replicates_per_point) for j in steps]
            angles = self._execute("steepest_ascent", points)
            # Eq. 5 of the seed paper: Y = |theta' - theta| / theta x 100 %
            errors = {j: float(relative_error_percent(float(np.mean(angles[j])), self.target)) for j in steps if j in angles}
            choice = choose_ascent_step(errors, planned, plan, extend_at_end=sa.extend_at_end,
                                        max_extra_steps=sa.max_extra_steps, chosen_step=sa.chosen_step,
                                        attempted=steps)
            decisions.append(choice.decision)
            if choice.extend_to is None:
                break
            self.log(f"steepest ascent: {choice.decision.reason}")
            steps = sorted(set(steps) | {choice.extend_to})
        if choice.centre_step is None:
            raise StudyStopped("no steepest-ascent run has a result; fix the failures and run the same command again",
                               field="stage.steepest_ascent")
        self.log(f"steepest ascent: centre step {choice.centre_step} -- {choice.decision.reason}")
        rows = self._run_rows("steepest_ascent", points,
                              lambda s: {"step": s.point, "relative_error_pct": errors.get(s.point)})
        self._save("steepest_ascent", {"factors": list(plan.factors), "runs": rows, "best_step": choice.best_step,
                                       "centre_step": choice.centre_step, "target_deg": self.target,
                                       "fixed": plan.fixed, "decisions": [d.to_dict() for d in decisions]})
        return plan, choice.centre_step

    def _response_surface(self, plan: AscentPlan, centre_step: int, factors: dict[str, Any]):
        from demcal.doe import Factor, box_behnken, central_composite, fit_response_surface

        cfg = self.cfg
        levels, level_decision = box_levels(plan, centre_step, cfg.box_behnken.levels)
        for name, (low, high) in levels.items():
            lowest, highest = physical_limits(name)
            if low < lowest or high > highest:
                raise DemcalError(f"the Box-Behnken levels of {name} ({low:g}..{high:g}) leave its physical limits "
                                  f"{lowest:g}..{highest:g}; choose another steepest_ascent.chosen_step or set "
                                  f"box_behnken.levels.{name}", field="box_behnken.levels")
        names = list(plan.factors)
        kind, kind_decision = response_design_kind(len(names))
        box = [Factor(n, levels[n][0], levels[n][1], factors[n].label) for n in names]
        if kind == "box_behnken":
            design = box_behnken(box, n_center=cfg.box_behnken.center_points)
        else:
            design = central_composite(box, alpha="face", n_center=cfg.box_behnken.center_points)
        points = [PointSpec(i + 1, {**plan.fixed, **{n: float(design.actual[i, j]) for j, n in enumerate(names)}},
                            cfg.study.replicates_per_point) for i in range(design.n_runs)]
        angles = self._execute("box_behnken", points)
        used = [i for i, p in enumerate(points) if p.point in angles]
        coded = np.asarray(design.coded)[used]
        response = np.array([np.mean(angles[points[i].point]) for i in used])
        decisions = [level_decision.to_dict(), kind_decision.to_dict()]
        if len(used) < len(points):
            decisions.append(Decision("runs used in the fit", len(used),
                                      f"{len(points) - len(used)} run(s) failed; fitted on the others").to_dict())
        surface, model, why = self._fit_surface(coded, response, box, failed=len(points) - len(used))
        decisions.append(Decision("model", model, why).to_dict())
        coded_by_point = {i + 1: {f.label: float(design.coded[i, j]) for j, f in enumerate(box)} for i in range(design.n_runs)}
        self._save("box_behnken", {
            "design": kind, "factors": {f.name: {"code": f.label, "low": f.low, "high": f.high, "centre": f.centre} for f in box},
            "fixed": plan.fixed, "runs": self._run_rows("box_behnken", points, lambda s: {"coded": coded_by_point[s.point]}),
            "analysis": surface.to_dict(), "decisions": decisions,
            "interacting_pairs": _interacting_pairs(surface)})
        self.log(f"response surface: R2 = {surface.r2:.4f}, model p = {surface.model_p:.3g}")
        return surface, box

    def _fit_surface(self, coded, response, box, failed: int):
        """The paper's quadratic model (Eq. 6); when failed runs leave it inestimable, the largest
        smaller model the remaining runs support (2FI, then linear), with the reason recorded."""
        from demcal.doe import fit_response_surface

        labels = [f.label for f in box]
        full = "quadratic polynomial in coded units (the paper's Eq. 6)"
        try:
            return fit_response_surface(coded, response, labels, model="quadratic", factors=box), "quadratic", full
        except DemcalError as exc:
            if failed == 0:
                raise
            first_error = str(exc)
        for model in ("2fi", "linear"):
            try:
                surface = fit_response_surface(coded, response, labels, model=model, factors=box)
            except DemcalError:
                continue
            self.log(f"response surface: the quadratic model is not estimable from the runs left ({first_error}); "
                     f"fitted the {model} model instead")
            return surface, model, (f"{failed} failed run(s) left the quadratic model inestimable ({first_error}); "
                                    f"the {model} model is the largest the remaining runs support")
        raise StudyStopped(f"box_behnken: {failed} run(s) failed and the {len(response)} left cannot fit even a "
                           f"linear model ({first_error}); see `demcal study status` for the failures, fix the "
                           "rig and run the same command again (finished runs are kept)")

    def _optimum(self, surface, box, plan: AscentPlan) -> dict[str, float]:
        from demcal.doe import optimize_to_target

        observed = (float(np.min(surface.response)), float(np.max(surface.response)))
        # desirability limits: the observed responses, widened to reach the target if they miss it
        opt = optimize_to_target(surface, self.target, box, lower=min(observed[0], self.target),
                                 upper=max(observed[1], self.target), seed=self.cfg.study.seed)
        actual = _as_dict(opt.actual, [f.name for f in box])
        actual = {k: float(f"{v:.6g}") for k, v in actual.items()}
        coded = _as_dict(opt.coded, [f.label for f in box])
        interval = [float(x) for x in np.ravel(opt.prediction_interval)] if opt.prediction_interval is not None else None
        summary = {"target_deg": self.target, "actual": actual, "coded": coded,
                   "predicted_deg": float(np.ravel(opt.predicted)[0]) if np.ndim(opt.predicted) else float(opt.predicted),
                   "prediction_interval_deg": interval,
                   "bounds": {f.name: [f.low, f.high] for f in box}}
        if hasattr(opt, "to_dict"):
            summary["details"] = _jsonable(opt.to_dict())
        summary["reachable"] = bool(getattr(opt, "reachable", True))
        decisions = []
        if not observed[0] <= self.target <= observed[1]:
            decisions.append(Decision("desirability limits", [min(observed[0], self.target), max(observed[1], self.target)],
                                      f"the target {self.target:g} deg lies outside the observed responses "
                                      f"{observed[0]:.4g}..{observed[1]:.4g} deg; widened the limits to reach it"))
        reason = (f"settings inside the box whose predicted angle equals the target {self.target:g} deg (Eq. 7), "
                  f"ranked by desirability; {getattr(opt, 'description', '')}".rstrip("; "))
        if not summary["reachable"]:
            reason = (f"no setting inside the box predicts {self.target:g} deg; took the closest "
                      f"(predicted {summary['predicted_deg']:.4g} deg) -- consider other ranges")
        decisions.append(Decision("optimum", actual, reason))
        self._save("optimum", {**summary, "decisions": [d.to_dict() for d in decisions]})
        self.log(f"optimum: {', '.join(f'{k} = {v:.4g}' for k, v in actual.items())} "
                 f"(predicted {summary['predicted_deg']:.3f} deg)")
        return actual

    def _verification(self, optimum: dict[str, float]) -> dict[str, Any]:
        from demcal.doe import relative_error_percent, verify_against_target

        cfg = self.cfg
        stage_plan = self.store.stage("steepest_ascent")
        fixed = stage_plan["fixed"] if stage_plan else {}
        params = {**fixed, **optimum}
        points = [PointSpec(i + 1, params, 1) for i in range(cfg.verification.runs)]
        angles = self._execute("verification", points)
        values = [angles[p.point][0] for p in points if p.point in angles]
        if len(values) < 2:
            raise StudyStopped("fewer than 2 verification runs have a result; a t-test needs 2 or more",
                               field="stage.verification")
        ver = verify_against_target(values, cfg.target.value_deg,
                                    physical_replicates=cfg.target.replicates_deg or None)
        test = _jsonable(ver.to_dict()) if hasattr(ver, "to_dict") else {
            "mean": float(ver.mean), "relative_error_percent": float(ver.relative_error_percent),
            "t": float(ver.t), "p": float(ver.p)}
        welch = getattr(ver, "welch_p", None)
        p = float(welch) if welch is not None else float(ver.p)
        which = "Welch two-sample t-test against the physical replicates" if welch is not None else "one-sample t-test"
        agrees = p > cfg.verification.alpha
        decision = Decision("verified", agrees, (
            f"{which}: p = {p:.3g} {'>' if agrees else '<='} {cfg.verification.alpha}: the simulated angle "
            f"{'does not differ' if agrees else 'differs'} significantly from the physical {cfg.target.value_deg:g} deg "
            f"(mean {float(ver.mean):.3f} deg, relative error {float(ver.relative_error_percent):.2f} %)"))
        rows = self._run_rows("verification", points, lambda s: {
            "relative_error_pct": float(relative_error_percent(angles[s.point][0], cfg.target.value_deg)) if s.point in angles else None})
        summary = {"params": params, "values_deg": values, "test": test, "verified": agrees,
                   "target_deg": cfg.target.value_deg}
        self._save("verification", {**summary, "runs": rows, "decisions": [decision.to_dict()]})
        self.log(f"verification: {decision.reason}")
        return summary


def _as_dict(value: Any, names: list[str]) -> dict[str, float]:
    if isinstance(value, dict):
        return {k: float(v) for k, v in value.items()}
    array = np.ravel(np.asarray(value, dtype=float))
    return {name: float(array[j]) for j, name in enumerate(names)}


def _jsonable(value: Any) -> Any:
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return _jsonable(value.tolist())
    if isinstance(value, (np.floating, float)):
        return None if not math.isfinite(float(value)) else float(value)
    if isinstance(value, np.integer):
        return int(value)
    if hasattr(value, "to_dict"):
        return _jsonable(value.to_dict())
    if hasattr(value, "__dataclass_fields__"):
        return _jsonable({k: getattr(value, k) for k in value.__dataclass_fields__})
    return value


def _interacting_pairs(surface, alpha: float = 0.05) -> list[list[str]]:
    """Factor pairs whose interaction term is significant (the paper's Figure 10); if none is,
    the pair with the smallest interaction p, so the report always shows one surface."""
    rows = [r for r in surface.anova if "*" in r.source]
    pairs = [r.source.split("*") for r in sorted(rows, key=lambda r: r.p) if r.p < alpha]
    if not pairs and rows:
        pairs = [min(rows, key=lambda r: r.p if np.isfinite(r.p) else 1.0).source.split("*")]
    return pairs


def run_study(cfg: StudyConfig, study_dir: str | Path, *, workers: int | None = None, dask: Any = None,
              inline: bool = False, progress: bool = False, log: Log | None = None, report: bool = True) -> StudyResult:
    """Run (or resume) a whole study in `study_dir`; write the report unless report=False."""
    simulation_context(cfg)  # validate the rig before connecting to a cluster or starting workers
    executor = make_executor(workers=workers or cfg.execution.workers, dask=dask,
                             max_retries=cfg.execution.max_retries, inline=inline)
    try:
        study = Study(cfg, study_dir, executor, log=log)
    except BaseException:
        executor.close()
        raise
    bar = RichProgress() if progress else None
    study.progress = bar or study.progress
    try:
        result = study.run()
    finally:
        if bar is not None:
            bar.close()
        executor.close()
        study.store.close()
    if report:
        from demcal.report import build_report

        build_report(study_dir)
    return result
