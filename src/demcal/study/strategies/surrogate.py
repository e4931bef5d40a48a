"""A Gaussian-process surrogate aimed at the target contour (beyond the paper).

1. Initial design: the Plackett-Burman screening (its significant factors are searched, the
   others sit at their middle level from then on) or, with `inputs = "all"`, a space-filling
   design (scipy.stats.qmc Sobol or Latin hypercube) over every factor.
2. Model: scikit-learn's GaussianProcessRegressor on every run (replicates as separate rows) in
   coded units of every factor (so the screening runs, made with the others at +-1, are not
   mistaken for runs at their middle; ARD length scales learn which factors matter), kernel C * Matern(ARD, nu 2.5) + WhiteKernel (the seed noise, learned); where
   points are repeated, the pooled replicate variance bounds the white noise from below (its
   lower 95 % confidence limit), so the model cannot explain seed noise as shape.
3. Sequential batches of `batch` points (default: the executor's width -- 2 local cores, the
   worker threads of a Dask cluster). The calibration candidate maximises the posterior
   probability P(|f(x) - target| < m) -- the stop rule's own quantity -- less a small preference
   for the prior (default the centre of the ranges) that picks one setting among the many on the
   target contour: prior_weight * mean squared coded distance. (Minimising the expected squared
   deviation (mu - target)^2 + sigma^2 instead, tried first, settles on a well-known setting that
   is off target rather than try an unknown one on it: its sigma^2 rewards what is known.) Each
   batch runs the candidate, a replicate of it while the seed noise has fewer than 2 degrees of
   freedom, then the points that most reduce the posterior variance at it (a replicate when the
   noise calls for it), the GP conditioned on the batch's pending points ("kriging believer").
4. Stop: P(|f(x) - target| < m) >= probability (0.95) at the candidate, with m the placement
   margin (default half the verification margin: the other half is the verification CI's), or
   the budget `max_runs` (verification included) is spent -- then the decision says how many
   runs it would take at the measured noise.
5. The calibrated set with its uncertainty: the seed sd (white noise), the posterior sd of the
   angle there, and each factor's range along the target contour inside the box.

Deterministic given the stored runs: the same runs give the same fits (fixed random_state,
fixed Sobol candidates) and the same next batch; a resumed study takes any batch it had
already planned from the store, so no finished run is repeated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy import stats

from demcal.errors import DemcalError
from demcal.study.records import Calibration, DesignPoint, PointResult
from demcal.study.screening import run_screening
from demcal.study.stages import Decision
from demcal.study.strategies import Strategy as _Strategy

STAGE = "surrogate"
INITIAL = "initial"
CANDIDATE_SEED = 20241  # the fixed Sobol candidate set (determinism)
# runs at the searched slice before the stop rule may end the search (the initial design alone
# never decides: its seed noise is not yet measured by replicates)
MIN_SEQUENTIAL = 2
MIN_REPLICATE_DF = 2  # replicate pairs asked for until the seed noise has this many degrees of freedom


class Options(BaseModel):
    """`[strategy] name = "surrogate"` and its keys."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: Literal["surrogate"] = "surrogate"
    inputs: Literal["significant", "all"] = "significant"  # significant: PB screening first
    initial_design: Literal["sobol", "latin_hypercube"] = "sobol"  # inputs = "all"
    initial_runs: int | None = Field(default=None, ge=3, le=1000)  # inputs = "all"; default 2k + 2
    batch: int | None = Field(default=None, ge=1, le=256)  # default: the executor's width
    max_runs: int = Field(default=60, ge=4, le=10000)  # every run of the study, verification included
    margin_deg: float | None = Field(default=None, gt=0, le=20)  # placement margin; default half the verification's
    probability: float = Field(default=0.95, ge=0.5, lt=1)
    prior: dict[str, float] = Field(default_factory=dict)  # preferred values (actual units); default the middles
    prior_weight: float = Field(default=0.25, ge=0, le=1)  # probability a corner (vs the prior) must gain to be preferred
    kernel_nu: Literal[0.5, 1.5, 2.5] = 2.5
    trend: bool = False  # add a linear-trend kernel term beside the Matern one
    length_scale_bounds: tuple[float, float] = (0.3, 100.0)  # coded units (the box is 2 wide)
    restarts: int = Field(default=4, ge=0, le=50)
    candidates: int = Field(default=2048, ge=64, le=65536)

    @model_validator(mode="after")
    def _bounds(self) -> "Options":
        low, high = self.length_scale_bounds
        if not (math.isfinite(low) and math.isfinite(high) and 0 < low < high):
            raise ValueError(f"length_scale_bounds ({low}, {high}) must be finite with 0 < low < high")
        for name, value in self.prior.items():
            if not math.isfinite(value):
                raise ValueError(f"prior.{name} is {value}; give a finite value inside the factor's range")
        return self


@dataclass(frozen=True)
class Posterior:
    mean: np.ndarray
    sd: np.ndarray  # of the noise-free angle (the white noise taken out)


def within(post: Posterior, target: float, margin: float) -> np.ndarray:
    """P(|f - target| < margin) under the posterior N(mean, sd^2)."""
    return stats.norm.cdf((target + margin - post.mean) / post.sd) - stats.norm.cdf((target - margin - post.mean) / post.sd)


class Model:
    """A fitted GP of the angle over the coded active factors."""

    def __init__(self, X: np.ndarray, y: np.ndarray, options: Options, noise_floor_var: float = 0.0,
                 kernel=None):
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, DotProduct, Matern, WhiteKernel

        self.X, self.y = X, y
        scale = float(np.std(y)) or 1.0
        self.y_scale = scale
        if kernel is None:
            floor = max(1e-6, noise_floor_var / scale**2)
            shape = ConstantKernel(1.0, (1e-2, 1e2)) * Matern(
                length_scale=np.ones(X.shape[1]), length_scale_bounds=options.length_scale_bounds, nu=options.kernel_nu)
            if options.trend:  # + a linear trend (Bayesian linear regression): every run informs the slopes
                shape = shape + ConstantKernel(0.1, (1e-4, 1e2)) * DotProduct(sigma_0=1.0, sigma_0_bounds="fixed")
            kernel = shape + WhiteKernel(max(0.1, 1.5 * floor), (floor, 2.0))
            optimizer, restarts = "fmin_l_bfgs_b", options.restarts
        else:
            optimizer, restarts = None, 0
        self.gp = GaussianProcessRegressor(kernel, normalize_y=True, n_restarts_optimizer=restarts, random_state=0,
                                           optimizer=optimizer)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            warnings.simplefilter("ignore", UserWarning)
            self.gp.fit(X, y)
        self.kernel = self.gp.kernel_

    @property
    def noise_var(self) -> float:
        """Seed-noise variance (deg^2): the learned white noise."""
        return float(self.kernel.k2.noise_level) * self.y_scale**2

    @property
    def length_scales(self) -> np.ndarray:
        shape = self.kernel.k1.k1 if hasattr(self.kernel.k1, "k1") and hasattr(self.kernel.k1.k1, "k2") \
            and hasattr(self.kernel.k1.k1.k2, "length_scale") else self.kernel.k1
        return np.atleast_1d(shape.k2.length_scale).astype(float)

    def posterior(self, Z: np.ndarray) -> Posterior:
        mean, sd = self.gp.predict(np.atleast_2d(Z), return_std=True)
        latent = np.maximum(sd**2 - self.noise_var, 1e-12)
        return Posterior(mean, np.sqrt(latent))

    def conditioned(self, Z: np.ndarray) -> "Model":
        """The same kernel, the pending points added at their predicted mean (kriging believer)."""
        if len(Z) == 0:
            return self
        Z = np.atleast_2d(Z)
        return Model(np.vstack([self.X, Z]), np.concatenate([self.y, self.posterior(Z).mean]), None, kernel=self.kernel)

    def variance_reduction(self, at: np.ndarray, Z: np.ndarray) -> np.ndarray:
        """How much one more run at each z lowers the posterior variance of f(at):
        cov(f(at), f(z))^2 / (var f(z) + noise)."""
        k1 = self.kernel.k1  # the noise-free part
        Xt = self.gp.X_train_
        L = self.gp.L_
        from scipy.linalg import solve_triangular

        a = np.atleast_2d(at)
        va = solve_triangular(L, k1(Xt, a), lower=True)
        vz = solve_triangular(L, k1(Xt, Z), lower=True)
        cov = k1(a, Z)[0] - (va.T @ vz)[0]
        var_z = k1.diag(Z) - np.sum(vz**2, axis=0)
        noise = float(self.kernel.k2.noise_level)
        return cov**2 / (np.maximum(var_z, 0.0) + noise)


class Strategy(_Strategy):
    name = "surrogate"
    Options = Options
    default_test = "equivalence"
    stages = ("screening", STAGE)

    def __init__(self, core, options: Options):
        super().__init__(core, options)
        self._used = 0

    # --- config checks (before any run) ---------------------------------------------------------

    @classmethod
    def check(cls, cfg, options: Options) -> None:
        names = cfg.factor_names
        for name, value in options.prior.items():
            if name not in names:
                raise DemcalError(f"'{name}' is not a study factor; use one of: {', '.join(names)}",
                                  field=f"strategy.prior.{name}")
            factor = cfg.factor(name)
            if not factor.low <= value <= factor.high:
                raise DemcalError(f"{value} lies outside the factor's range {factor.low}..{factor.high}; give a "
                                  "value inside it", field=f"strategy.prior.{name}")
        initial = cls.initial_size(cfg, options)
        least = initial + cfg.verification.runs + 1
        if options.max_runs < least:
            raise DemcalError(f"max_runs = {options.max_runs} cannot hold the initial design ({initial} runs), one "
                              f"more run and verification.runs ({cfg.verification.runs}); raise it to at least "
                              f"{least} (60 or more for a noisy model)", field="strategy.max_runs")
        if options.inputs == "all" and options.initial_runs is not None and options.initial_runs < len(names) + 1:
            raise DemcalError(f"{options.initial_runs} runs cannot start a model of {len(names)} factors; give at "
                              f"least {len(names) + 1}", field="strategy.initial_runs")
        if options.margin_deg is not None and options.margin_deg > cfg.margin_deg:
            raise DemcalError(f"a placement margin of {options.margin_deg} deg is wider than the verification margin "
                              f"({cfg.margin_deg} deg): the verification could not confirm it; lower it",
                              field="strategy.margin_deg")

    @staticmethod
    def initial_size(cfg, options: Options) -> int:
        if options.inputs == "all":
            return options.initial_runs or 2 * len(cfg.factors) + 2
        return cfg.screening.runs * cfg.study.replicates_per_point

    @property
    def stages(self) -> tuple[str, ...]:  # type: ignore[override]
        return (INITIAL if self.options.inputs == "all" else "screening", STAGE)

    def verification_budget(self) -> int | None:
        return max(0, self.options.max_runs - self._used)

    # --- the calibration --------------------------------------------------------------------------

    def calibrate(self) -> Calibration:
        from threadpoolctl import threadpool_limits

        # one BLAS thread: the fits are small, and the cores belong to the simulations
        with threadpool_limits(limits=1):
            return self._calibrate()

    def _calibrate(self) -> Calibration:
        core, cfg, opt = self.core, self.cfg, self.options
        target = core.target
        names = list(cfg.factor_names)
        if opt.inputs == "significant":
            screening = run_screening(core)
            active = list(screening.significant)
            fixed = dict(screening.fixed)
            X = np.array([[screening.coded[p.point][n] for n in names] for p in screening.points for _ in p.angles])
            y = np.array([a for p in screening.points for a in p.angles])
            initial_decisions = [Decision("surrogate inputs", active, (
                "the significant factors of the screening are searched; the others sit at their middle level. "
                "The model sees every factor (ARD length scales), so the screening runs, taken with the others "
                "at +-1, are not mistaken for runs at the middle"))]
            initial_runs = sum(len(p.runs) for p in screening.points)
        else:
            active, fixed = list(names), {}
            results, design_name = self._space_filling(active)
            X = np.array([self._coded(p.params, names) for p in results for _ in p.angles])
            y = np.array([a for p in results for a in p.angles])
            initial_decisions = [Decision("surrogate inputs", active, (
                f"every factor (strategy.inputs = 'all'): a {design_name} design of {len(results)} runs"))]
            initial_runs = sum(len(p.runs) for p in results)
        self._used = initial_runs
        initial_count = len(y)
        if len(y) < 3:
            from demcal.study.core import StudyStopped

            raise StudyStopped(f"only {len(y)} initial run(s) have a result; a Gaussian process needs at least 3",
                               field=f"stage.{STAGE}")
        self.names, self.active, self.fixed = names, active, fixed
        self._search = np.array([names.index(n) for n in active])
        verification_margin = cfg.margin_deg
        margin = opt.margin_deg or verification_margin / 2
        prior = np.zeros(len(names))
        for n in active:
            prior[names.index(n)] = self._coded_value(n, opt.prior.get(n, cfg.factor(n).middle))
        batch = self._batch_size()
        candidates = self._candidates(prior)
        sequence: list[dict[str, Any]] = []
        iterations: list[dict[str, Any]] = []
        planned = {r.point: r for r in core.stored_runs(STAGE)}  # what a killed study had planned
        next_point = 1
        decisions = list(initial_decisions)
        decisions.append(Decision("placement margin", margin, (
            f"+-{margin:g} deg: " + ("set in the config (strategy.margin_deg)" if opt.margin_deg else
                                     f"half the verification margin {verification_margin:g} deg; the other half "
                                     "is left to the verification mean's CI"))))
        decisions.append(Decision("batch size", batch, (
            ("set in the config (strategy.batch)" if opt.batch else f"the executor runs {batch} at once")
            + "; kept for the whole study (stored), so a resumed study plans the same batches")))
        stop_reason, stop_kind = "", ""
        while True:
            model = self._fit(X, y)
            best = self._candidate(model, candidates, target, margin, prior)
            noise_sd = math.sqrt(model.noise_var)
            reserve = self._verification_reserve(noise_sd, verification_margin, margin)
            iterations.append({"batch": len(iterations) + 1, "runs_used": self._used, "noise_sd_deg": noise_sd,
                               "predicted_deg": best["mean"], "posterior_sd_deg": best["sd"],
                               "probability": best["probability"], "params": self._actual(best["x"]),
                               "length_scales": dict(zip(names, model.length_scales.tolist()))})
            on_slice = len(y) - initial_count
            measured = self._replicates(X, y)[1] >= MIN_REPLICATE_DF or opt.batch == 1 and on_slice >= 2 * MIN_SEQUENTIAL
            if (best["probability"] >= opt.probability and on_slice >= MIN_SEQUENTIAL and measured
                    and self._still_sure(model, best, X, y, target, verification_margin, margin)):
                stop_kind = "reached"
                stop_reason = (f"P(|angle - {target:g}| < {margin:g} deg) = {best['probability']:.3f} >= "
                               f"{opt.probability} at the candidate (predicted {best['mean']:.3f} +- {best['sd']:.3f} "
                               f"deg) after {self._used} runs")
                break
            # only once the seed noise is measured: an early model that explains noise as shape
            # can put the whole box on one side of the target by mistake
            reach = self._reachable(model, candidates, target, y) if measured and on_slice >= MIN_SEQUENTIAL else None
            if reach is not None:
                stop_kind, stop_reason = "unreachable", reach
                break
            room = opt.max_runs - reserve - self._used
            if room <= 0:
                stop_kind = "budget"
                stop_reason = self._budget_message(best, noise_sd, margin, reserve, verification_margin)
                break
            q = min(batch, room)
            points, reasons = self._plan_batch(model, best, candidates, target, margin, q, next_point, planned)
            results = core.evaluate(STAGE, points)
            for spec, result, why in zip(points, results, reasons):
                coded = self._coded(spec.params, names)
                sequence.append({"point": spec.point, "batch": len(iterations),
                                 "params": {n: spec.params[n] for n in active},
                                 "coded": {n: float(coded[names.index(n)]) for n in active},
                                 "kind": why["kind"], "reason": why["reason"], "angles_deg": list(result.angles),
                                 "predicted_deg": why["mean"], "predicted_sd_deg": why["sd"],
                                 "seeds": [r.seed for r in result.runs], "status": [r.status for r in result.runs]})
                for angle in result.angles:
                    X = np.vstack([X, coded])
                    y = np.append(y, angle)
            self._used += sum(len(r.runs) for r in results)
            next_point += len(points)
            self._save(sequence, iterations, decisions, None, status="running")
            core.log(f"surrogate: batch {len(iterations)} ({len(points)} runs, {self._used} used): candidate "
                     f"{best['mean']:.3f} +- {best['sd']:.3f} deg, P = {best['probability']:.3f}, seed sd {noise_sd:.3g}")
        calibrated = {**fixed, **self._actual(best["x"])}
        calibrated = {n: calibrated[n] for n in names}
        contour = self._contour_ranges(model, candidates, target, margin)
        uncertainty = {"seed_sd_deg": noise_sd, "posterior_sd_deg": best["sd"], "predicted_deg": best["mean"],
                       "probability": best["probability"], "margin_deg": margin, "stop": stop_kind,
                       "contour_ranges": contour["ranges"], "contour_fraction": contour["fraction"],
                       "runs_used": self._used, "verification_reserve": reserve}
        decisions.append(Decision("stop", stop_kind, stop_reason))
        decisions.append(Decision("calibrated set", self._actual(best["x"]), (
            f"the setting most likely within +-{margin:g} deg of {target:g} deg near the prior (P = "
            f"{best['probability']:.3f}): predicted {best['mean']:.3f} deg, "
            f"posterior sd {best['sd']:.3f} deg, seed sd {noise_sd:.3g} deg; along the target contour inside the box "
            + (", ".join(f"{n} {lo:.4g}..{hi:.4g}" for n, (lo, hi) in contour["ranges"].items())
               if contour["ranges"] else "no setting is predicted within the margin"))))
        core.log(f"surrogate: {stop_reason}")
        self._save(sequence, iterations, decisions, {
            "params": calibrated, "active": active, "fixed": fixed, **uncertainty,
            "model": self._model_summary(model), "grids": self._grids(model, best["x"], target)}, status="done")
        return Calibration(params=calibrated, calibrated=tuple(active), predicted_deg=best["mean"],
                           uncertainty=uncertainty, runs_used=self._used, decisions=tuple(decisions))

    # --- data -------------------------------------------------------------------------------------

    def _coded_value(self, name: str, value: float) -> float:
        f = self.cfg.factor(name)
        # coded level: c = 2 (x - mid) / (high - low)
        return 2.0 * (float(value) - f.middle) / (f.high - f.low)

    def _coded(self, params: dict[str, float], active: list[str]) -> np.ndarray:
        return np.array([self._coded_value(n, params[n]) for n in active])

    def _actual_value(self, name: str, c: float) -> float:
        f = self.cfg.factor(name)
        # actual level: x = mid + c (high - low) / 2
        return float(f"{f.middle + 0.5 * float(np.clip(c, -1.0, 1.0)) * (f.high - f.low):.6g}")

    def _actual(self, x: np.ndarray) -> dict[str, float]:
        """The searched factors of a full coded vector, in actual units."""
        return {n: self._actual_value(n, x[self.names.index(n)]) for n in self.active}

    def _space_filling(self, active: list[str]) -> tuple[list[PointResult], str]:
        from scipy.stats import qmc

        n = self.initial_size(self.cfg, self.options)
        k = len(active)
        if self.options.initial_design == "sobol":
            # the first n points of a scrambled Sobol sequence (its next power of two, truncated)
            unit = qmc.Sobol(d=k, scramble=True, seed=self.cfg.study.seed).random_base2(int(math.ceil(math.log2(n))))[:n]
            name = "scrambled Sobol"
        else:
            unit = qmc.LatinHypercube(d=k, seed=self.cfg.study.seed).random(n)
            name = "Latin hypercube"
        points = [DesignPoint(i + 1, {n: self._actual_value(n, 2.0 * c - 1.0) for n, c in zip(active, row)}, 1)
                  for i, row in enumerate(unit)]
        results = self.core.evaluate(INITIAL, points)
        self.core.save_stage(INITIAL, {"design": self.options.initial_design, "factors": active,
                                       "runs": [r.row(coded=dict(zip(active, (2.0 * unit[i] - 1.0).tolist())))
                                                for i, r in enumerate(results)]},
                             [Decision("initial design", name, f"{n} runs of a {name} design over {k} factors "
                                       "(scipy.stats.qmc), seeded by study.seed")])
        return results, name

    def _batch_size(self) -> int:
        stored = self.core.store.meta("surrogate_batch")
        if stored:
            return int(stored)
        batch = self.options.batch or max(1, int(getattr(self.core.executor, "width", 1)))
        self.core.store.set_meta("surrogate_batch", batch)
        return batch

    @staticmethod
    def _replicates(X: np.ndarray, y: np.ndarray) -> tuple[float, int]:
        """(pooled within-point sum of squares, its degrees of freedom) over repeated settings."""
        groups: dict[tuple, list[float]] = {}
        for row, value in zip(X, y):
            groups.setdefault(tuple(np.round(row, 9)), []).append(float(value))
        ss = sum(float(np.sum((np.array(v) - np.mean(v)) ** 2)) for v in groups.values() if len(v) > 1)
        return ss, sum(len(v) - 1 for v in groups.values() if len(v) > 1)

    def _noise_floor(self, X: np.ndarray, y: np.ndarray) -> float:
        """A lower limit of the seed variance from repeated settings (0 without replicates): the
        median of its sampling distribution, s^2_pooled * chi2_{0.5, df} / df. Without it a GP with
        few runs in many dimensions explains seed noise as shape and grows overconfident (measured:
        half the true seed sd at 2 deg noise, and calibrations 1.2-1.6 deg off, stopped as sure)."""
        ss, df = self._replicates(X, y)
        if df < 1 or ss <= 0:
            return 0.0
        return ss / df * float(stats.chi2.ppf(0.5, df)) / df

    def _still_sure(self, model: Model, best: dict[str, Any], X: np.ndarray, y: np.ndarray, target: float,
                    verification_margin: float, margin: float) -> bool:
        """The stop rule again with a pessimistic seed noise where one run's noise may be as large
        as the verification margin: the upper quartile limit of the replicate variance,
        s^2_pooled * df / chi2_{0.25, df}, where it exceeds the model's and the margin. There a
        few replicates that happened to agree, and a model that learned its noise from them, would
        stop the search sure of a set that is off by more than the verification can absorb
        (measured at 2 deg noise: 0.875 of the calibrations within 0.8 deg without the check,
        0.975 with it). Quieter models keep their own noise (the check would only cost runs)."""
        ss, df = self._replicates(X, y)
        if df < 1 or ss <= 0:
            return True
        pessimistic = ss / df * df / float(stats.chi2.ppf(0.25, df))
        if pessimistic <= model.noise_var or math.sqrt(pessimistic) < verification_margin:
            return True
        from sklearn.gaussian_process.kernels import WhiteKernel

        kernel = model.kernel.k1 + WhiteKernel(pessimistic / model.y_scale**2, "fixed")
        refit = Model(model.X, model.y, self.options, kernel=kernel)
        probability = float(within(refit.posterior(best["x"][None, :]), target, margin)[0])
        best["pessimistic_probability"] = probability
        return probability >= self.options.probability

    def _fit(self, X: np.ndarray, y: np.ndarray) -> Model:
        return Model(X, y, self.options, noise_floor_var=self._noise_floor(X, y))

    # --- the acquisition --------------------------------------------------------------------------------

    def _embed(self, search: np.ndarray) -> np.ndarray:
        """Full coded vectors from the searched factors' levels (the others at 0, their middle)."""
        full = np.zeros((len(search), len(self.names)))
        full[:, self._search] = search
        return full

    def _candidates(self, prior: np.ndarray) -> np.ndarray:
        from scipy.stats import qmc

        m = int(math.ceil(math.log2(self.options.candidates)))
        unit = qmc.Sobol(d=len(self.active), scramble=True, seed=CANDIDATE_SEED).random_base2(m)
        return np.vstack([self._embed(2.0 * unit - 1.0), np.zeros(len(self.names)), prior])

    def _observed_rows(self, model: "Model") -> np.ndarray:
        """Every run (repeats kept) on the search slice."""
        others = np.setdiff1d(np.arange(len(self.names)), self._search)
        return model.X[np.all(np.abs(model.X[:, others]) < 1e-9, axis=1)] if len(others) else model.X

    def _observed(self, model: "Model") -> np.ndarray:
        """Distinct run settings that lie on the search slice (the others at their middle)."""
        rows = np.unique(np.round(model.X, 12), axis=0)
        others = np.setdiff1d(np.arange(len(self.names)), self._search)
        return rows[np.all(np.abs(rows[:, others]) < 1e-9, axis=1)] if len(others) else rows

    def _loss(self, post: Posterior, X: np.ndarray, target: float, margin: float, prior: np.ndarray) -> np.ndarray:
        """-P(|f(x) - target| < margin) + prior_weight * d^2: the stop rule's own probability, and
        a preference for the prior (d^2: mean squared coded distance, 1 from the centre to a corner)
        that picks one setting among the many on the target contour. Far from any chance (all P
        below 1e-9) the expected squared deviation (mu - target)^2 + sigma^2 ranks instead."""
        distance = np.sum((X[:, self._search] - prior[self._search]) ** 2, axis=1) / len(self._search)
        probability = within(post, target, margin)
        if float(np.max(probability)) < 1e-9:
            scale = margin**2
            return ((post.mean - target) ** 2 + post.sd**2) / scale + self.options.prior_weight * distance
        return -probability + self.options.prior_weight * distance

    def _candidate(self, model: Model, candidates: np.ndarray, target: float, margin: float,
                   prior: np.ndarray) -> dict[str, Any]:
        from scipy.optimize import minimize

        pool = np.vstack([candidates, self._observed(model)])
        loss = self._loss(model.posterior(pool), pool, target, margin, prior)
        best_x, best_loss = pool[int(np.argmin(loss))], float(np.min(loss))
        k = len(self._search)

        def objective(z: np.ndarray) -> float:
            x = self._embed(z[None, :])
            return float(self._loss(model.posterior(x), x, target, margin, prior)[0])

        for start in pool[np.argsort(loss, kind="stable")[:3]]:
            result = minimize(objective, start[self._search], method="L-BFGS-B", bounds=[(-1.0, 1.0)] * k,
                              options={"maxiter": 60})
            if result.fun < best_loss - 1e-12:
                best_x, best_loss = self._embed(np.clip(result.x, -1.0, 1.0)[None, :])[0], float(result.fun)
        best_x = np.round(best_x, 6)
        post = model.posterior(best_x[None, :])
        mean, sd = float(post.mean[0]), float(post.sd[0])
        probability = float(within(post, target, margin)[0])
        return {"x": best_x, "mean": mean, "sd": sd, "probability": probability, "loss": best_loss,
                "expected_squared_deviation": (mean - target) ** 2 + sd**2}

    def _plan_batch(self, model: Model, best: dict[str, Any], candidates: np.ndarray, target: float, margin: float,
                    q: int, first_point: int, planned: dict) -> tuple[list[DesignPoint], list[dict]]:
        chosen: list[np.ndarray] = [best["x"]]
        observed = {tuple(np.round(row, 6)) for row in model.X}
        reasons = [{"kind": "replicate" if tuple(best["x"]) in observed else "candidate", "mean": best["mean"],
                    "sd": best["sd"], "reason": (
                        f"the calibration candidate: the setting most likely within the margin of {target:g} deg "
                        f"near the prior (predicted {best['mean']:.3f} +- {best['sd']:.3f} deg, P within +-{margin:g} = "
                        f"{best['probability']:.3f})" + (" -- a replicate of a point already run" if
                                                          tuple(best["x"]) in observed else ""))}]
        _, df = self._replicates(self._observed_rows(model), np.zeros(len(self._observed_rows(model))))
        if df < MIN_REPLICATE_DF and q >= 2:
            chosen.append(best["x"])
            reasons.append({"kind": "replicate", "mean": best["mean"], "sd": best["sd"], "reason": (
                f"a replicate of the candidate: the seed noise is measured by repeated settings ({df} degree(s) of "
                f"freedom so far, {MIN_REPLICATE_DF} wanted) before the model's sd is trusted")})
        while len(chosen) < q:
            fantasy = model.conditioned(np.array(chosen))
            pool = np.vstack([candidates, np.array(chosen), self._observed(model)])
            at = best["x"]
            gain = fantasy.variance_reduction(at, pool)
            z = np.round(pool[int(np.argmax(gain))], 6)
            post = model.posterior(z[None, :])
            replicate = tuple(z) in observed or any(np.allclose(z, c) for c in chosen)
            reasons.append({"kind": "replicate" if replicate else "variance", "mean": float(post.mean[0]),
                            "sd": float(post.sd[0]), "reason": (
                                "the run that most lowers the posterior variance at the candidate, the batch's "
                                "earlier points counted as pending" + (" -- a replicate: the seed noise dominates "
                                                                      "there" if replicate else ""))})
            chosen.append(z)
        points = []
        for i, x in enumerate(chosen):
            number = first_point + i
            params = {**self.fixed, **self._actual(x)}
            params = {n: params[n] for n in self.cfg.factor_names}
            stored = planned.get(number)
            if stored is not None:
                # a resumed study runs what it had planned (bit for bit), never a near copy of it
                if any(abs(stored.params.get(n, math.inf) - v) > 1e-6 * max(1.0, abs(v)) for n, v in params.items()):
                    self.core.log(f"surrogate: point {number} was planned as {stored.params} before the interruption "
                                  f"(recomputed {params}); keeping the stored plan")
                params = dict(stored.params)
            points.append(DesignPoint(number, params, 1))
        return points, reasons

    def _reachable(self, model: Model, candidates: np.ndarray, target: float, y: np.ndarray) -> str | None:
        """A reason to stop when the whole box is predicted (99 %) above or below the target, and
        the runs agree (95 % of them on that side): a model that took the effects for noise (a
        flat mean, a small latent sd) must not declare a reachable target out of reach."""
        post = model.posterior(candidates)
        low, high = float(np.min(post.mean - 2.576 * post.sd)), float(np.max(post.mean + 2.576 * post.sd))
        side = np.mean(y > target) if target < low else np.mean(y < target)
        if (target < low or target > high) and side >= 0.95:
            return (f"the target {target:g} deg lies outside what the box can give (predicted {low:.2f}..{high:.2f} deg "
                    "at 99 % over all settings): widen or move the factor ranges so they bracket the target")
        return None

    def _verification_reserve(self, noise_sd: float, verification_margin: float, margin: float) -> int:
        """Runs to keep for verification: what a TOST needs at the measured seed sd if the set is
        off by half the placement margin (80 % power), within verification.runs..max_runs."""
        from demcal.doe import equivalence_runs_needed

        cfg = self.cfg
        if cfg.verification_test != "equivalence":
            return cfg.verification.runs
        needed = equivalence_runs_needed(noise_sd, verification_margin, bias=margin / 2, alpha=cfg.verification.alpha)
        return int(min(cfg.verification_max_runs, max(cfg.verification.runs, needed)))

    def _budget_message(self, best: dict[str, Any], noise_sd: float, margin: float, reserve: int,
                        verification_margin: float) -> str:
        """Why the search stopped on budget, and the budget the measured noise calls for: the runs'
        worth of information the stop rule needs at the candidate, n = (z tau / gap)^2 with gap the
        room left between the candidate's mean and the margin (the whole margin if it proves on
        target), plus a TOST's runs at the same noise."""
        from demcal.doe import equivalence_runs_needed

        opt = self.options
        z = stats.norm.ppf(0.5 + opt.probability / 2)
        off = abs(best["mean"] - self.core.target)
        gap = margin - off
        now = noise_sd**2 / max(best["sd"] ** 2, 1e-12)  # runs' worth of information at the candidate
        head = (f"the budget strategy.max_runs = {opt.max_runs} is spent ({self._used} runs, {reserve} kept for "
                f"verification) at P = {best['probability']:.3f} < {opt.probability}")
        if gap <= 0:
            head += (f"; the best setting is predicted {best['mean']:.2f} deg, {off:.2f} deg from the target (more than "
                     f"the +-{margin:g} deg placement margin): more runs may move it, or the ranges miss the target")
            gap = margin
        need = max(0.0, (z * noise_sd / gap) ** 2 - now)
        verify = equivalence_runs_needed(noise_sd, verification_margin, bias=margin / 2, alpha=self.cfg.verification.alpha)
        total = int(math.ceil(self._used + need + verify))
        return head + (f"; at the measured seed sd {noise_sd:.3g} deg about {int(math.ceil(need))} more runs near the "
                       f"candidate and {verify} verification runs would reach it: strategy.max_runs = {total} "
                       f"(or a wider verification.margin_deg, or a quieter model)")

    # --- what the report shows ------------------------------------------------------------------------

    def _contour_ranges(self, model: Model, candidates: np.ndarray, target: float, margin: float) -> dict[str, Any]:
        post = model.posterior(candidates)
        near = np.abs(post.mean - target) <= margin
        ranges = {}
        if near.any():
            for name in self.active:
                j = self.names.index(name)
                ranges[name] = (self._actual_value(name, float(np.min(candidates[near, j]))),
                                self._actual_value(name, float(np.max(candidates[near, j]))))
        return {"ranges": ranges, "fraction": float(np.mean(near))}

    def _model_summary(self, model: Model) -> dict[str, Any]:
        return {"kernel": str(model.kernel), "length_scales": dict(zip(self.names, model.length_scales.tolist())),
                "noise_sd_deg": math.sqrt(model.noise_var), "n_runs": int(len(model.y)),
                "log_marginal_likelihood": float(model.gp.log_marginal_likelihood_value_)}

    def _grids(self, model: Model, x: np.ndarray, target: float, size: int = 31) -> list[dict]:
        """GP mean and sd over each pair of searched factors (the others at the calibrated set), for
        the report; with more than 4 searched factors, the pairs of the 4 shortest length scales."""
        axis = np.linspace(-1.0, 1.0, size)
        active = self.active
        index = [self.names.index(n) for n in active]
        if len(active) == 1:
            Z = np.tile(x, (size, 1))
            Z[:, index[0]] = axis
            post = model.posterior(Z)
            return [{"pair": [active[0]], "axes": [[self._actual_value(active[0], c) for c in axis]],
                     "mean": np.round(post.mean, 4).tolist(), "sd": np.round(post.sd, 4).tolist()}]
        scales = model.length_scales[index]
        keep = sorted(np.argsort(scales, kind="stable")[:4].tolist())
        grids = []
        for i, a in enumerate(keep):
            for b in keep[i + 1:]:
                ga, gb = np.meshgrid(axis, axis)
                Z = np.tile(x, (size * size, 1))
                Z[:, index[a]], Z[:, index[b]] = ga.ravel(), gb.ravel()
                post = model.posterior(Z)
                grids.append({"pair": [active[a], active[b]],
                              "axes": [[self._actual_value(active[a], c) for c in axis],
                                       [self._actual_value(active[b], c) for c in axis]],
                              "mean": np.round(post.mean.reshape(size, size), 4).tolist(),
                              "sd": np.round(post.sd.reshape(size, size), 4).tolist()})
        return grids

    def _save(self, sequence, iterations, decisions, result, status: str) -> None:
        self.core.save_stage(STAGE, {"sequence": sequence, "iterations": iterations, "result": result,
                                     "target_deg": self.core.target, "active": self.active, "fixed": self.fixed,
                                     "max_runs": self.options.max_runs}, decisions, status=status)
