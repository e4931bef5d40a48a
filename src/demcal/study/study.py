"""The calibration study: a strategy finds the calibrated set, the core verifies it.

`run_study(cfg, study_dir, ...)` runs the strategy the config names (`[strategy] name`: the seed
paper's chain, sections 3.1-3.4, or the Gaussian-process surrogate) and then the verification at
fresh seeds. Every run is keyed by (simulation context, stage, point, replicate, parameters,
seed) in the study store, so running the same command again resumes: finished runs are reused,
unfinished ones are queued again, and the analyses are recomputed from the stored runs, so the
final result of a resumed study equals that of an uninterrupted one.

The study never builds the report: `demcal calibrate` (the CLI) or `demcal.report.build_report`
does, from the store.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from demcal.study.config import StudyConfig
from demcal.study.context import (effective_rig, read_lab_result, resolved_materials, rig_materials,
                                  simulation_context)
from demcal.study.core import Log, NullProgress, RichProgress, StudyCore, StudyStopped
from demcal.study.executors import Executor, make_executor
from demcal.study.records import Calibration, VerificationRecord
from demcal.study.strategies import strategy_class
from demcal.study.verification import run_verification

__all__ = ["RichProgress", "Study", "StudyResult", "StudyStopped", "effective_rig", "read_lab_result",
           "resolved_materials", "rig_materials", "run_study", "simulation_context"]


@dataclass(frozen=True)
class StudyResult:
    study_dir: Path
    strategy: str
    calibrated: dict[str, float]
    significant: tuple[str, ...]
    verification: dict[str, Any]
    stages: tuple[dict[str, Any], ...]
    calibration: Calibration | None = None
    verification_record: VerificationRecord | None = None

    @property
    def verified(self) -> bool:
        return bool(self.verification.get("verified"))

    @property
    def revised(self) -> bool:
        """The calibrated set is one the strategy named after the tested set failed its
        verification (not verified)."""
        return bool(self.calibration and self.calibration.uncertainty.get("revised"))

    def to_dict(self) -> dict[str, Any]:
        return {"study_dir": str(self.study_dir), "strategy": self.strategy, "calibrated": self.calibrated,
                "significant": list(self.significant), "verification": self.verification,
                "uncertainty": self.calibration.uncertainty if self.calibration else {},
                "revised": self.revised,
                "runs_used": self.calibration.runs_used + len(self.verification.get("values_deg", []))
                if self.calibration else None}


class Study(StudyCore):
    """One study directory + its config + an executor, run by the config's strategy."""

    def __init__(self, cfg: StudyConfig, study_dir: str | Path, executor: Executor, *, progress=None,
                 log: Log | None = None):
        super().__init__(cfg, study_dir, executor, progress=progress, log=log)
        self.strategy = strategy_class(cfg.strategy_name)(self, cfg.strategy_options)

    def run(self) -> StudyResult:
        cfg, store = self.cfg, self.store
        store.set_meta("config", {**cfg.to_toml_dict(), "base_dir": cfg.base_dir})
        store.set_meta("context_hash", self.context_hash)
        store.set_meta("strategy", cfg.strategy_name)
        store.set_meta("stages", [*self.strategy.stages, "verification"])
        materials = resolved_materials(cfg)
        if not materials and "rig" in self.runner_options:
            materials = rig_materials(self.runner_options["rig"])
        store.set_meta("materials", materials)
        store.set_meta("target", {"angle_deg": cfg.target.value_deg, "replicates_deg": cfg.target.replicates_deg,
                                  "optimum_target_deg": self.target})
        store.set_meta("verification", {"test": cfg.verification_test, "margin_deg": cfg.margin_deg,
                                        "margin_source": cfg.margin_source()})
        store.set_meta("executor", self.executor.description)
        store.set_meta("started_at", store.meta("started_at") or time.time())
        store.set_meta("status", "running")

        calibration = self.strategy.calibrate()
        batch = max(1, int(store.meta("surrogate_batch") or self.executor.width))
        verification = run_verification(self, calibration, budget=self.strategy.verification_budget(), batch=batch,
                                        design=self.strategy.verification_design())
        if verification.returned:  # its first runs showed more seed noise than the search measured: search again
            calibration = self.strategy.search_again(verification)
            verification = run_verification(self, calibration, budget=self.strategy.verification_budget(),
                                            batch=batch, design=self.strategy.verification_design(),
                                            first_point=len(verification.points) + 1,
                                            earlier=verification.decisions[-1:])
        if not verification.verified:  # the tested set failed: the strategy may name a better one from every run
            calibration = self.strategy.revise(calibration, verification) or calibration
        result = StudyResult(self.dir, cfg.strategy_name, calibration.params, calibration.calibrated,
                             verification.summary(), tuple(store.stages()), calibration, verification)
        store.set_meta("calibrated", calibration.params)
        store.set_meta("calibrated_factors", list(calibration.calibrated))
        store.set_meta("uncertainty", calibration.uncertainty)
        store.set_meta("verified", verification.verified)
        store.set_meta("run_ids", sorted(self.used_run_ids))  # the runs of this result (a resumed, changed config
        store.set_meta("status", "finished")                 # leaves the earlier config's in the store too)
        store.set_meta("finished_at", time.time())
        (self.dir / "result.json").write_text(json.dumps(result.to_dict(), indent=2, sort_keys=True, default=str) + "\n")
        return result


def run_study(cfg: StudyConfig, study_dir: str | Path, *, workers: int | None = None, dask: Any = None,
              inline: bool = False, progress: bool = False, log: Log | None = None,
              report: bool = False) -> StudyResult:
    """Run (or resume) a whole study in `study_dir`. The report is the CLI's job
    (`demcal.report.build_report(study_dir)`); `report=True` is refused with that hint."""
    if report:
        raise TypeError("run_study no longer builds the report; call demcal.report.build_report(study_dir) "
                        "after it (demcal calibrate does)")
    cfg.strategy_options  # noqa: B018 -- the strategy's options are validated before anything starts
    simulation_context(cfg)  # validate the rig before connecting to a cluster or starting workers
    executor = make_executor(workers=workers or cfg.execution.workers, dask=dask,
                             max_retries=cfg.execution.max_retries, inline=inline)
    try:
        study = Study(cfg, study_dir, executor, log=log)
    except BaseException:
        executor.close()
        raise
    bar = RichProgress() if progress else None
    study.progress = bar or NullProgress()
    try:
        return study.run()
    finally:
        if bar is not None:
            bar.close()
        executor.close()
        study.store.close()
