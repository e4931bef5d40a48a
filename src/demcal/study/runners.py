"""Virtual tests a study can run, and the worker-side wrapper that runs one of them.

A runner is any importable function `runner(params: dict, seed: int, out_dir, **options) -> dict`
returning at least {"angle_deg": float} (the value the study fits); the study names it as
"module:function" (`runner` key) and passes `runner_options` as keyword arguments. Shipped here:

- `rig_runner` (also under its older name `repose_runner`, the default): a registered rig of
  demcal.rigs (the study's `rig`: the repose test, the inclined plane, a user's own);
- `planted_response`: an analytic response surface with planted effects and seeded noise, for
  testing the orchestration and for demos (it is not physics and says so in its result).
"""

from __future__ import annotations

import dataclasses
import importlib
import os
import socket
import time
import traceback
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path
from typing import Any, Callable

import numpy as np

from demcal.dem.materials import PAPER_FACTOR_NAMES
from demcal.errors import DemcalError
from demcal.study.records import jsonable

Runner = Callable[..., dict]


@lru_cache(maxsize=16)
def resolve_runner(spec: str) -> Runner:
    module_name, function_name = spec.split(":")
    return getattr(importlib.import_module(module_name), function_name)


@lru_cache(maxsize=1)
def engine_version() -> str:
    from importlib.metadata import PackageNotFoundError, version

    import demcal

    try:
        warp = version("warp-lang")
    except PackageNotFoundError:  # pragma: no cover
        warp = "absent"
    return f"demcal {demcal.__version__}; warp-lang {warp}"


@dataclass(frozen=True)
class RunTask:
    """One run as the study hands it to an executor (picklable: it travels to Dask workers)."""

    run_id: str
    stage: str
    point: int
    replicate: int
    params: dict[str, float]
    seed: int
    out_dir: str  # absolute
    runner: str  # "module:function"
    runner_options: dict[str, Any] = field(default_factory=dict)
    capture_output: bool = False  # local workers send stdout/stderr to out_dir/run.log

    def with_output_captured(self) -> "RunTask":
        return dataclasses.replace(self, capture_output=True)


@dataclass(frozen=True)
class RunOutcome:
    """What a worker hands back for one run: the runner's result or its error, with timings."""

    ok: bool
    result: dict[str, Any] | None
    error: str | None
    user_error: bool = False  # a DemcalError (bad parameters), not a crash
    started_at: float | None = None
    finished_at: float | None = None
    wall_time_s: float | None = None
    host: str | None = None
    engine_version: str | None = None
    lost: bool = False  # the worker died (crashed process, killed Dask worker): may be retried

    @staticmethod
    def worker_lost(error: str, attempts: int) -> "RunOutcome":
        return RunOutcome(ok=False, result=None, error=f"worker lost after {attempts} attempt(s): {error}",
                          finished_at=time.time(), lost=True)


def execute_run(task: RunTask) -> RunOutcome:
    """Run one design point on a worker (a local process or a Dask worker); never raises for
    runner errors -- they come back as RunOutcome(ok=False, error=...) so the study records them."""
    started = time.time()
    host = f"{socket.gethostname()}:{os.getpid()}"
    out_dir = Path(task.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    with _output_to(out_dir / "run.log" if task.capture_output else None):
        ok, result, error, user_error = _execute(task)
    finished = time.time()
    return RunOutcome(ok=ok, result=result, error=error, user_error=user_error, started_at=started,
                      finished_at=finished, wall_time_s=finished - started, host=host,
                      engine_version=engine_version())


class _output_to:
    """Send this process's stdout/stderr (file descriptors, so C-level prints too) to a file."""

    def __init__(self, path: Path | None):
        self.path = path

    def __enter__(self):
        if self.path is None:
            return self
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        self._saved = (os.dup(1), os.dup(2))
        self._file = open(self.path, "a")
        os.dup2(self._file.fileno(), 1)
        os.dup2(self._file.fileno(), 2)
        return self

    def __exit__(self, *exc):
        if self.path is None:
            return False
        import sys

        sys.stdout.flush()
        sys.stderr.flush()
        os.dup2(self._saved[0], 1)
        os.dup2(self._saved[1], 2)
        os.close(self._saved[0])
        os.close(self._saved[1])
        self._file.close()
        return False


def _execute(task: RunTask) -> tuple[bool, dict[str, Any] | None, str | None, bool]:
    try:
        runner = resolve_runner(task.runner)
        result = runner(dict(task.params), int(task.seed), Path(task.out_dir), **task.runner_options)
        if not isinstance(result, dict) or "angle_deg" not in result:
            raise DemcalError(f"runner {task.runner} returned {type(result).__name__} without 'angle_deg'; "
                              "return a dict with at least angle_deg", field="runner")
        value = result["angle_deg"]
        try:
            if isinstance(value, (bool, np.bool_, str, bytes)) or np.ndim(value) != 0:
                raise TypeError
            angle = float(value)
        except (TypeError, ValueError):
            raise DemcalError(f"runner {task.runner} returned angle_deg = {value!r} ({type(value).__name__}); "
                              "return it as a number of degrees", field="runner") from None
        if not np.isfinite(angle):
            raise ValueError(f"runner returned a non-finite angle_deg ({angle})")
        if not -180.0 <= angle <= 180.0:  # 1e300 or -400 is no angle: said here, not by the ANOVA as a bad column
            raise DemcalError(f"runner {task.runner} returned angle_deg = {angle:g}, not an angle in degrees "
                              "(-180..180); check the runner's unit and what it measures", field="runner")
        result = jsonable(result)
        ok, error, user_error = True, None, False
    except DemcalError as exc:
        ok, result, error, user_error = False, None, f"{exc}", True
    except Exception as exc:  # noqa: BLE001 -- a crashed simulation is recorded, not fatal
        ok, result, error, user_error = False, None, f"{type(exc).__name__}: {exc}\n{traceback.format_exc(limit=8)}", False
    return ok, result, error, user_error


# --- the analytic plug-in ------------------------------------------------------------------

# Planted effects in coded units (half the PB "effect"), loosely shaped like the paper's Table 6:
# X2, X3 and X5 matter, X1, X4, X6 hardly.
PLANTED_LINEAR = dict(zip(PAPER_FACTOR_NAMES, (0.08, 0.96, 0.80, 0.05, 0.45, -0.04)))  # X1..X6
# the paper's Table 2 ranges of X1..X6
PLANTED_RANGES = dict(zip(PAPER_FACTOR_NAMES, ((0.01, 0.09), (0.8, 1.0), (0.01, 0.2), (0.01, 0.2), (0.6, 0.8),
                                               (0.01, 0.05))))


def planted_response(params: dict[str, float], seed: int, out_dir: str | Path | None = None, *,
                     intercept: float = 33.0,
                     linear: dict[str, float] | None = None,
                     interactions: dict[str, float] | None = None,
                     quadratic: dict[str, float] | None = None,
                     ranges: dict[str, list[float]] | None = None,
                     noise_sd: float = 0.15,
                     sleep_s: float = 0.0,
                     fail_when: dict[str, float] | list[dict[str, float]] | None = None,
                     crash_when: dict[str, float] | None = None,
                     crash_once_marker: str | None = None) -> dict[str, Any]:
    """angle = b0 + sum b_i c_i + sum b_ij c_i c_j + sum b_ii c_i^2 + N(0, noise_sd), seeded.

    c_i = 2 (x_i - mid_i) / (high_i - low_i) is the coded level of x_i in `ranges` (default: the
    paper's Table 2). Interaction keys are "a*b". `sleep_s` stands in for simulation time;
    `fail_when = {name: value, ...}` (or a list of such) raises when every listed parameter has
    that value, and
    `crash_when` kills the worker process (os._exit) at such a point every time, and
    `crash_once_marker = "path"` kills it the first time, when the marker file does not exist yet
    (all three to test failure handling).
    """
    linear = PLANTED_LINEAR if linear is None else linear
    ranges = {k: tuple(v) for k, v in (ranges or PLANTED_RANGES).items()}
    for when in ([fail_when] if isinstance(fail_when, dict) else fail_when or []):
        if all(name in params and abs(params[name] - value) < 1e-12 for name, value in when.items()):
            raise RuntimeError(f"planted failure at {when}")
    if crash_when and all(name in params and abs(params[name] - value) < 1e-12 for name, value in crash_when.items()):
        os._exit(3)
    if crash_once_marker is not None:
        marker = Path(crash_once_marker)
        try:
            with marker.open("x"):
                pass
        except FileExistsError:
            pass
        else:
            os._exit(3)  # like a segfault: the worker process vanishes mid-run

    def coded(name: str) -> float:
        low, high = ranges[name]
        return 2.0 * (float(params[name]) - 0.5 * (low + high)) / (high - low)

    # Second-order polynomial in coded units (Eq. 6 form of the seed paper)
    angle = intercept
    angle += sum(b * coded(name) for name, b in linear.items() if name in params)
    for key, b in (interactions or {}).items():
        first, second = key.split("*")
        angle += b * coded(first) * coded(second)
    angle += sum(b * coded(name) ** 2 for name, b in (quadratic or {}).items())
    rng = np.random.default_rng(seed)
    angle += float(rng.normal(0.0, noise_sd)) if noise_sd > 0 else 0.0
    if sleep_s > 0:
        time.sleep(sleep_s)
    return {"angle_deg": float(angle), "runner": "planted_response (analytic, not DEM)"}


# --- the default: a registered rig (demcal.rigs.registry) -----------------------------------------


def rig_runner(params: dict[str, float], seed: int, out_dir: str | Path | None = None, *,
               rig: str | dict[str, Any], rig_name: str = "repose", pictures: bool = True,
               response: str | None = None) -> dict[str, Any]:
    """One run of the registered rig ``rig_name`` at the design point ``params`` (contact parameters
    by their study names) -> the record the study stores (RigResult.study_record).

    ``rig`` is the rig's full config as a TOML dict (the study merges its materials and templates
    into it before any run, through the rig's ``with_study``; see study.context.effective_rig) or a
    path/preset name. ``response`` names the measured response the study fits (the rig's default when
    None): the record carries it as ``response`` / ``response_value`` and, as the key stored records
    and plug-in runners use, ``angle_deg``. An unmeasurable response is NaN: the run is recorded as failed.
    Pictures (PNG) the rig wrote into ``out_dir`` are listed under "pictures".
    """
    from demcal.rigs.registry import get_rig

    bench = get_rig(rig_name)
    response = bench.check_response(response, field="runner_options.response")
    config = bench.load_config(rig, overrides=params)
    result = bench.run(config, None, seed, out_dir if pictures else None)
    out = result.study_record(response)
    if out_dir is not None:
        out["pictures"] = sorted(p.name for p in Path(out_dir).glob("*.png"))
    return out


# The name repose studies were stored under before the Rig contract (their run ids hash it): the same runner.
repose_runner = rig_runner
