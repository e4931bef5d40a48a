"""demcal.study: the calibration study -- config, core (store, executors, evaluate), strategies.

    from demcal.study import load_study_config, run_study
    cfg = load_study_config("examples/tea-quick.toml")        # DemcalError names field + fix
    result = run_study(cfg, "study-tea-quick", workers=2)     # or dask="tcp://host:8786" / a Client
    result.calibrated, result.significant, result.verification, result.calibration.uncertainty

    StudyStore("study-tea-quick").runs() / .stages() / .counts()   # the SQLite record

Strategies (`[strategy] name = ...`): demcal.study.strategies.paper (the seed paper's chain) and
demcal.study.strategies.surrogate (Gaussian-process batches); a strategy asks
`StudyCore.evaluate(stage, points)` for runs and returns a `Calibration`.
"""

from demcal.study.config import StudyConfig, load_study_config, parse_study_config
from demcal.study.core import StudyCore, StudyStopped
from demcal.study.executors import DaskExecutor, InlineExecutor, LocalExecutor, make_executor
from demcal.study.records import Calibration, DesignPoint, PointResult, RunResult, VerificationRecord
from demcal.study.store import RunRecord, StudyStore
from demcal.study.study import Study, StudyResult, effective_rig, run_study

__all__ = ["Calibration", "DaskExecutor", "DesignPoint", "InlineExecutor", "LocalExecutor", "PointResult", "RunRecord",
           "RunResult", "Study", "StudyConfig", "StudyCore", "StudyResult", "StudyStopped", "StudyStore",
           "VerificationRecord", "effective_rig", "load_study_config", "make_executor", "parse_study_config",
           "run_study"]
