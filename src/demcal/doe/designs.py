"""Experimental designs in coded and actual levels, standard and seeded random run order.

Every generator returns a :class:`Design` whose rows are in *standard order*
(Design-Expert's "Std"); ``run_order[i]`` is the run number ("Run") of standard row i --
the identity unless a ``seed`` was given, then a seeded random permutation.
"""

from __future__ import annotations

import csv
import io
import math
from dataclasses import dataclass, field
from itertools import combinations
from pathlib import Path

import numpy as np
import pyDOE3

from demcal.doe.factors import Factor, coded_to_actual
from demcal.errors import DemcalError, one_line, prepare_output_file, write_atomic


def _frozen(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class Design:
    """A design: ``coded`` and ``actual`` are (n, k) in standard order.

    ``dummy_coded`` (n, d) holds the unused Plackett-Burman columns ("dummy factors",
    the error estimate of a screening analysis) named by ``dummy_names``.
    """

    kind: str
    factors: tuple[Factor, ...]
    coded: np.ndarray
    actual: np.ndarray
    run_order: np.ndarray
    dummy_coded: np.ndarray = field(default_factory=lambda: _frozen(np.zeros((0, 0))))
    dummy_names: tuple[str, ...] = ()
    n_center: int = 0
    seed: int | None = None

    @property
    def n_runs(self) -> int:
        return int(self.coded.shape[0])

    @property
    def labels(self) -> tuple[str, ...]:
        return tuple(f.label for f in self.factors)

    @property
    def std_order(self) -> np.ndarray:
        return np.arange(1, self.n_runs + 1)

    def run_sequence(self) -> np.ndarray:
        """Standard-order row indices in the order the runs are to be made."""
        return np.argsort(self.run_order, kind="stable")

    def to_rows(self) -> list[dict]:
        """One dict per run, in run order: std, run, actual levels by label, coded levels."""
        rows = []
        for i in self.run_sequence():
            row: dict = {"std": int(i + 1), "run": int(self.run_order[i])}
            for j, f in enumerate(self.factors):
                row[f.label] = float(self.actual[i, j])
            for j, f in enumerate(self.factors):
                row[f"{f.label}_coded"] = float(self.coded[i, j])
            for j, name in enumerate(self.dummy_names):
                row[name] = float(self.dummy_coded[i, j])
            rows.append(row)
        return rows

    def bounds_comment(self) -> str:
        """The ``# bounds:`` line that lets ``demcal doe analyze`` code actual levels."""
        return "# bounds: " + ", ".join(f"{f.label}={f.low:.10g}:{f.high:.10g}" for f in self.factors)

    def to_csv(self, path, response_column: str | None = None) -> Path:
        """Write the run sheet (run order). A leading ``#`` line records the factor bounds;
        ``response_column`` adds an empty column to fill in with results."""
        path = prepare_output_file(path, field="path")
        rows = self.to_rows()
        header = list(rows[0].keys()) + ([response_column] if response_column else [])
        names = one_line(", ".join(f"{f.label}={f.name}" for f in self.factors))
        fh = io.StringIO(newline="")
        fh.write(f"# demcal design: {self.kind}; {self.n_runs} runs; seed={self.seed}; factors: {names}\n")
        fh.write(one_line(self.bounds_comment()) + "\n")
        w = csv.writer(fh)
        w.writerow(header)
        for r in rows:
            vals = [f"{v:.10g}" if isinstance(v, float) else v for v in r.values()]
            w.writerow(vals + ([""] if response_column else []))
        return write_atomic(path, fh.getvalue())  # no half-written sheet if the disk fills


def _run_order(n: int, seed: int | None) -> np.ndarray:
    """Run number of each standard row: identity, or a permutation drawn with ``seed``."""
    if seed is None:
        return np.arange(1, n + 1)
    if int(seed) < 0:
        raise DemcalError(f"must be >= 0, got {seed}", field="seed")
    sequence = np.random.default_rng(seed).permutation(n)
    order = np.empty(n, dtype=int)
    order[sequence] = np.arange(1, n + 1)
    return order


def _check_factors(factors, minimum: int, kind: str) -> tuple[Factor, ...]:
    factors = tuple(factors)
    if len(factors) < minimum:
        raise DemcalError(f"needs at least {minimum} factors, got {len(factors)}", field=f"{kind}.factors")
    labels = [f.label for f in factors]
    repeated = sorted({lab for lab in labels if labels.count(lab) > 1})
    if repeated:
        raise DemcalError(f"factor {', '.join(repeated)} is given more than once; give each factor once",
                          field=f"{kind}.factors")
    return factors


def _make(kind, factors, coded, seed, **kw) -> Design:
    coded = np.asarray(coded, dtype=float)
    order = _run_order(coded.shape[0], seed)
    order.setflags(write=False)
    return Design(kind=kind, factors=factors, coded=_frozen(coded),
                  actual=_frozen(coded_to_actual(coded, factors)), run_order=order, seed=seed, **kw)


def plackett_burman(factors, n_runs: int | None = None, seed: int | None = None) -> Design:
    """Plackett-Burman screening design (pyDOE3's ``pbdesign``) with dummy columns.

    ``n_runs`` defaults to the smallest multiple of 4 that leaves at least 3 unused
    columns (dummy factors) for the error term: 12 runs for the paper's 6 factors.
    """
    factors = _check_factors(factors, 2, "plackett_burman")
    k = len(factors)
    if n_runs is None:
        n_runs = 4 * math.ceil((k + 4) / 4)
    if n_runs % 4 or n_runs < k + 1:
        raise DemcalError(f"must be a multiple of 4 and > {k} (the factor count), got {n_runs}",
                          field="plackett_burman.n_runs")
    full = pyDOE3.pbdesign(n_runs - 1)
    if full.shape[0] != n_runs:
        raise DemcalError(f"no Plackett-Burman design of {n_runs} runs is available (pyDOE3 gave "
                          f"{full.shape[0]}); try 12, 16, 20 or 24", field="plackett_burman.n_runs")
    dummies = full[:, k:]
    names = tuple(f"D{i + 1}" for i in range(dummies.shape[1]))
    return _make("pb", factors, full[:, :k], seed, dummy_coded=_frozen(dummies), dummy_names=names)


def box_behnken(factors, n_center: int = 5, seed: int | None = None) -> Design:
    """Box-Behnken design: every factor pair at (+/-1, +/-1), the rest at 0, plus centre points.

    Three factors and 5 centre points give the paper's 17 runs (Table 9) in Design-Expert's
    standard order (first factor of each pair varying fastest). Built on pyDOE3's ``bbdesign``
    (all pairs: 4 factors 24 + centres, 5 factors 40 + centres, 6 factors 60 + centres).
    """
    factors = _check_factors(factors, 3, "box_behnken")
    if n_center < 0:
        raise DemcalError(f"must be >= 0, got {n_center}", field="box_behnken.n_center")
    k = len(factors)
    edges = pyDOE3.bbdesign(k, center=1)[:-1]
    # pyDOE3 lists each pair block as (--, -+, +-, ++); Design-Expert as (--, +-, -+, ++)
    n_pairs = len(list(combinations(range(k), 2)))
    perm = np.concatenate([4 * b + np.array([0, 2, 1, 3]) for b in range(n_pairs)])
    coded = np.vstack([edges[perm], np.zeros((n_center, k))])
    return _make("bbd", factors, coded, seed, n_center=n_center)


def ccd_alpha(k: int, n_center: int, alpha) -> float:
    """Axial distance of a central composite design: rotatable (2^k)^(1/4), orthogonal, face = 1."""
    n_fact = 2**k
    if isinstance(alpha, (int, float)):
        if not (math.isfinite(alpha) and alpha > 0):
            raise DemcalError(f"must be a finite number > 0, got {alpha}", field="central_composite.alpha")
        return float(alpha)
    if alpha == "rotatable":
        # rotatable CCD: alpha = F^(1/4)
        return n_fact**0.25
    if alpha == "face":
        return 1.0
    if alpha == "orthogonal":
        # orthogonal CCD: alpha = (F (sqrt(N) - sqrt(F))^2 / 4)^(1/4), N = F + 2k + n0
        n_total = n_fact + 2 * k + n_center
        return (n_fact * (math.sqrt(n_total) - math.sqrt(n_fact)) ** 2 / 4) ** 0.25
    raise DemcalError(f"unknown alpha {alpha!r}; use rotatable, orthogonal, face or a number",
                      field="central_composite.alpha")


def central_composite(factors, alpha="rotatable", n_center: int | None = None,
                      seed: int | None = None) -> Design:
    """Central composite design: full 2^k factorial at +/-1 (pyDOE3 ``ff2n``), 2k axial
    points at +/-alpha, centre points (default 6 for k >= 3, 5 for k = 2).

    Factor ``low``/``high`` are the factorial points, as in Design-Expert; axial points
    lie outside them unless ``alpha="face"``.
    """
    factors = _check_factors(factors, 2, "central_composite")
    k = len(factors)
    if n_center is None:
        n_center = 5 if k == 2 else 6
    if n_center < 0:
        raise DemcalError(f"must be >= 0, got {n_center}", field="central_composite.n_center")
    a = ccd_alpha(k, n_center, alpha)
    factorial = pyDOE3.ff2n(k)[:, ::-1]  # first factor varies fastest (standard order)
    axial = np.zeros((2 * k, k))
    for j in range(k):
        axial[2 * j, j], axial[2 * j + 1, j] = -a, a
    coded = np.vstack([factorial, axial, np.zeros((n_center, k))])
    return _make("ccd", factors, coded, seed, n_center=n_center)


def ascent_start(low, high, direction):
    """Where a steepest-ascent path starts: the end of the range it moves away from (the paper's
    Table 7 starts at the low ends of factors with a positive effect)."""
    return np.where(np.asarray(direction) >= 0, low, high) if np.ndim(direction) else (low if direction >= 0 else high)


def ascent_path_value(start, signed_step, step_number):
    """The value at step ``step_number`` (1 = the start) of a steepest-ascent path.

    # Steepest-ascent path: x_j = x_start + (j - 1) * sign(effect) * step
    """
    return start + (step_number - 1) * signed_step


def steepest_ascent(factors, effects, steps=None, *, start=None, n_runs: int = 5,
                    base_step_coded: float = 0.5, ascent: bool = True, hold=()) -> Design:
    """A steepest-ascent (or descent) path from effect signs and step sizes.

    ``steps`` are step magnitudes in actual units, one per factor; each factor moves by
    ``sign(effect) * step`` per run (reversed for ``ascent=False``). Without ``steps`` the
    Box-Wilson path is used: coded steps proportional to the effects, the largest-effect
    factor moving ``base_step_coded`` coded units per run. ``start`` (actual) defaults to
    the end of each factor's range the path moves away from (the paper's Table 7 starts at
    the low ends). Factors in ``hold`` stay at their centre (coded 0) on every run.
    """
    factors = _check_factors(factors, 1, "steepest_ascent")
    hold = tuple(hold)
    k = len(factors)
    effects = np.asarray(effects, dtype=float).ravel()
    if effects.size != k or not np.all(np.isfinite(effects)):
        raise DemcalError(f"needs one finite effect per factor ({k}), got {effects.tolist()}",
                          field="steepest_ascent.effects")
    if n_runs < 2:
        raise DemcalError(f"must be >= 2, got {n_runs}", field="steepest_ascent.n_runs")
    direction = np.sign(effects) * (1.0 if ascent else -1.0)
    half = np.array([f.half_range for f in factors])
    if steps is None:
        emax = np.max(np.abs(effects))
        if emax == 0:
            raise DemcalError("all effects are zero; there is no direction to move",
                              field="steepest_ascent.effects")
        # Box-Wilson path: coded step proportional to the effect
        step_actual = base_step_coded * np.abs(effects) / emax * half
    else:
        step_actual = np.abs(np.asarray(steps, dtype=float).ravel())
        if step_actual.size != k:
            raise DemcalError(f"needs one step per factor ({k}), got {step_actual.size}",
                              field="steepest_ascent.steps")
        if not np.all(np.isfinite(step_actual)):
            raise DemcalError(f"steps must be finite numbers, got {step_actual.tolist()}", field="steepest_ascent.steps")
    if start is None:
        start = ascent_start(np.array([f.low for f in factors]), np.array([f.high for f in factors]), direction)
    start = np.asarray(start, dtype=float).ravel()
    if start.size != k:
        raise DemcalError(f"needs one start value per factor ({k}), got {start.size}",
                          field="steepest_ascent.start")
    if not np.all(np.isfinite(start)):
        raise DemcalError(f"start values must be finite numbers, got {start.tolist()}", field="steepest_ascent.start")
    path = ascent_path_value(start[None, :], (direction * step_actual)[None, :], np.arange(1, n_runs + 1)[:, None])
    coded = np.column_stack([f.to_coded(path[:, j]) for j, f in enumerate(factors)])
    all_factors = factors + hold
    coded = np.column_stack([coded, np.zeros((n_runs, len(hold)))])
    return _make("steepest", _check_factors(all_factors, 1, "steepest_ascent"), coded, None)
