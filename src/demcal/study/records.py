"""Typed records the study's stages exchange (the store keeps their JSON payloads for the report).

    DesignPoint  -> core.evaluate(stage, points) -> [PointResult(runs=[RunResult, ...])]
    ScreeningRecord   the significant factors, their effects, the others' middle levels
    Calibration       a strategy's calibrated set with its uncertainty and decisions
    VerificationRecord  both tests at fresh seeds, and whether the set is verified
"""

from __future__ import annotations

import math
from pathlib import PurePath
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demcal.study.plain import jsonable  # noqa: F401  (re-exported: the study's one JSON helper)
from demcal.study.stages import Decision


@dataclass(frozen=True)
class DesignPoint:
    """One design point of a stage: its parameters (all factors, actual units) and replicates."""

    point: int
    params: dict[str, float]
    replicates: int = 1


@dataclass(frozen=True)
class RunResult:
    """One run of a design point as the store holds it."""

    run_id: str
    stage: str
    point: int
    replicate: int
    params: dict[str, float]
    seed: int
    status: str  # queued | running | finished | failed
    angle_deg: float | None  # the fitted response (finished runs only)
    error: str | None = None
    out_dir: str | None = None
    pictures: tuple[str, ...] = ()  # relative to the study directory
    wall_time_s: float | None = None

    @property
    def finished(self) -> bool:
        return self.status == "finished" and self.angle_deg is not None


@dataclass(frozen=True)
class PointResult:
    """A design point with its runs (one per replicate)."""

    point: int
    params: dict[str, float]
    runs: tuple[RunResult, ...]

    @property
    def angles(self) -> tuple[float, ...]:
        return tuple(r.angle_deg for r in self.runs if r.finished)

    @property
    def finished(self) -> bool:
        return bool(self.angles)

    @property
    def mean(self) -> float | None:
        return float(np.mean(self.angles)) if self.angles else None

    def row(self, **extra: Any) -> dict[str, Any]:
        """The stage table row the store and the report keep."""
        return {"point": self.point, "params": self.params, "angles_deg": list(self.angles),
                "angle_deg": self.mean, "run_ids": [r.run_id for r in self.runs],
                "seeds": [r.seed for r in self.runs], "status": [r.status for r in self.runs],
                "pictures": [p for r in self.runs for p in r.pictures], **extra}


@dataclass(frozen=True)
class ScreeningRecord:
    """What the Plackett-Burman screening found."""

    significant: tuple[str, ...]  # in the config's factor order
    effects: dict[str, float]  # factor -> PB effect (deg, high - low)
    coefficients: dict[str, float]  # factor -> main-effect coefficient in coded units (effect / 2)
    fixed: dict[str, float]  # the non-significant factors at their middle level
    points: tuple[PointResult, ...]
    coded: dict[int, dict[str, float]]  # point -> factor name -> coded level
    decisions: tuple[Decision, ...]


@dataclass(frozen=True)
class NoiseCheck:
    """A check of the seed noise the strategy measured on the verification's runs so far: after its
    first `runs` runs, after twice as many, ... before the first look, and at every look that goes
    on, while `keep` runs are left. Where their variance is too large for it (posterior predictive
    p < `level`: the mean over the strategy's seed-sd nodes of P(chi2_{n-1} >= (n - 1) s^2 / sd^2)),
    the verification stops there, untested, and the strategy searches again with those runs
    (`Strategy.search_again`)."""

    runs: int
    noise_sd_deg: tuple[float, ...]  # the seed sds the strategy's stop rule averaged over
    level: float
    reason: str
    keep: int = 0  # runs the verification must still have left for a return to be worth it


@dataclass(frozen=True)
class VerificationDesign:
    """How a strategy asks the sequential verification to be run, fixed before its first run from
    what the strategy measured: the runs at the first look and the most looks (1: a single TOST),
    and optionally a check of its seed noise on the first runs (NoiseCheck)."""

    first: int
    looks: int
    reason: str
    check: NoiseCheck | None = None


@dataclass(frozen=True)
class Calibration:
    """A strategy's answer: the calibrated set (every factor), how it was found, how sure it is."""

    params: dict[str, float]  # every factor (the non-calibrated ones at their middle level)
    calibrated: tuple[str, ...]  # the factors the strategy set (the rest: middle levels)
    predicted_deg: float | None  # the model's angle at the set
    uncertainty: dict[str, Any] = field(default_factory=dict)  # e.g. seed sd, posterior sd, contour ranges
    runs_used: int = 0  # runs the strategy spent (verification excluded)
    decisions: tuple[Decision, ...] = ()


@dataclass(frozen=True)
class VerificationRecord:
    """Runs at the calibrated set with fresh seeds; the paper's t-test and the equivalence test."""

    params: dict[str, float]
    values_deg: tuple[float, ...]
    test: str  # the test that decided: "equivalence" | "t-test"
    t_test: dict[str, Any]
    equivalence: dict[str, Any]
    margin_deg: float
    verified: bool
    points: tuple[PointResult, ...]
    decisions: tuple[Decision, ...]
    # the noise check stopped it after its first runs, untested: the strategy searches again
    returned: bool = False
    noise_check: dict[str, Any] | None = None  # the check's figures (n, sd, p, level), when one ran

    def summary(self) -> dict[str, Any]:
        """The verification summary of result.json and StudyResult.verification."""
        return {"params": self.params, "values_deg": list(self.values_deg), "test": self.t_test,
                "equivalence": self.equivalence, "decided_by": self.test, "margin_deg": self.margin_deg,
                "verified": self.verified, "n": len(self.values_deg),
                **({"noise_check": self.noise_check} if self.noise_check is not None else {})}


