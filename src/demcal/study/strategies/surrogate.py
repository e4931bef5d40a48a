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
   worker threads of a Dask cluster). The candidate is sought on one search path fixed by the
   initial runs (`search = "path"`, the default): the line through the prior along the searched
   factors' main effects (least squares; the direction of the paper's steepest ascent), clipped
   to the box from the corner they predict lowest to the one they predict highest. It crosses
   the target wherever the main effects say the box reaches it, and the runs pin down that one
   crossing as a 1-D root instead of spreading over the (k-1)-dimensional target contour, where
   each setting has one or two runs and the GP's dips decide (docs/study.md: sd 2 deg, 360
   studies, accuracy / verified 0.831 / 0.775 -> 0.872 / 0.825). Where the path misses the
   target (a saddle: no setting on it likely within the margin, the box holding one) the search
   leaves it for the box. `search = "box"`: anywhere on the searched slice. Where the slice
   itself cannot reach the target (its setting nearest the target predicted beyond it, P >= 0.9,
   once the seed noise is measured) a factor the screening held joins the search: the one whose
   screening main effect moves the angle towards the target with the largest t (at least 1) at
   the measured seed sd; two runs probe it at that level from the nearest setting, and the path
   goes on along it (decision "recruited factor"; never where screening.significant names the
   factors).
   The calibration candidate maximises the posterior probability P(|f(x) - target| < m) -- the
   stop rule's own quantity -- less a small preference for the prior (default the centre of the
   ranges) that picks one setting among the many on the target contour (or the path's
   crossings): prior_weight * mean squared coded distance; a setting already run competes
   without that penalty (keep_run_settings), so the candidate stays where its runs are.
   (Minimising the expected squared deviation (mu - target)^2 + sigma^2 instead, tried first,
   settles on a well-known setting that is off target rather than try an unknown one on it: its
   sigma^2 rewards what is known.) Each
   batch runs the candidate, a replicate of it while the seed noise has fewer than 2 degrees of
   freedom; with `batch_fill = "replicates"`, where the candidate is a setting already run (its
   runs kept it the candidate), the rest of the batch replicates it: a run at the set informs its
   angle with no shape bias, a run elsewhere only through the kernel; otherwise the points that
   most reduce the posterior variance at the candidate (half the weight) and at the settings next
   most likely on the target contour (the other half), the GP conditioned on the batch's pending
   points ("kriging believer").
4. Stop, on the chance that the study ends placed AND verified: S = P(|f - target| < m and a
   TOST of the runs left passes), f ~ N(mu, s^2) at the candidate (`success_probability`), the
   seed sd averaged over its posterior (by default its profile marginal likelihood over the shape
   hyperparameters, above the replicates' floor; `noise_posterior = "corrected"`: the white noise,
   REML-corrected, with its residual degrees of freedom n - tr(H)). "reached": S >= probability (0.95); "balanced": no number of further search runs
   (each one a run the verification loses) is expected to raise S -- the budget is split between
   search and verification by the measured seed sd, not by a fixed share (with placement_weight w
   the runs are weighed as N / (S P^w), P = P(|f - T| < m): more search, less verification); "budget": the runs
   left are what a TOST on target needs (80 % power) -- then the decision says how many runs it
   would take; "unreachable": the box is predicted (99 %) wholly above or below the target. m is
   the placement margin (default half the verification margin).
5. The calibrated set with its uncertainty: the seed sd (white noise), the posterior sd of the
   angle there, and each factor's range along the target contour inside the box.
6. After a verification that fails (`revise`): its runs join the model as replicates of the tested
   set, the candidate is chosen again, and a setting the model now prefers is the calibrated set
   reported -- NOT verified, the verdict kept the tested set's (decision "revised set").
7. The noise check (`noise_check`, once a study): the verification's runs so far are checked
   against the seed sd the stop rule averaged over (posterior predictive p of their variance);
   where they spread too widely for it, they go back to the search, untested, as replicates of
   the tested set (`search_again`: the search replayed to the stop it made, the runs taken there),
   and the set it stops at next is verified at fresh seeds after them (decision "search again").

Deterministic given the stored runs: the same runs give the same fits (fixed random_state,
fixed Sobol candidates) and the same next batch; a resumed study takes any batch it had
already planned from the store, so no finished run is repeated.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass, replace
from typing import Annotated, Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator
from scipy import stats

from demcal.errors import DemcalError
from demcal.study.records import (Calibration, DesignPoint, NoiseCheck, PointResult, VerificationDesign,
                                  VerificationRecord)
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
# the search leaves the path for the box when the path's best setting is this unlikely within the
# placement margin (predicted > 2.5 sd off) while the box holds one at least this likely, and ten
# times more (an uncertain box rarely reaches 0.5: P within +-m of a setting known to +-4m is ~0.2)
PATH_MISSES = 0.01
BOX_REACHES = 0.05
# a held factor joins the search once the slice's nearest setting to the target is this likely
# beyond it (the target outside the slice's reach), if its screening effect points the way with
# at least this t (its coefficient over its standard error at the measured seed sd)
RECRUIT_BEYOND = 0.9
RECRUIT_T = 1.0


class Options(BaseModel):
    """`[strategy] name = "surrogate"` and its keys."""

    # strict: TOML's types, as the study config's tables (`batch = true` is not batch 1)
    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)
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
    keep_run_settings: bool = True  # a setting already run needs no preference to stay the candidate
    # the batch beside a candidate already run: variance-reducing points, or replicates of it
    # (docs/study.md: sd 0.25 deg median 29 runs instead of 33; sd 2 and 5 deg within the seed sets' spread)
    batch_fill: Literal["variance", "replicates"] = "variance"
    # a seed sd measured beforehand (e.g. benchmarks/repose_seeds.py: 10 seeds at one setting) and its
    # degrees of freedom (runs - 1 per setting): pooled with the study's own replicates
    seed_sd_deg: float | None = Field(default=None, gt=0, le=30)
    seed_sd_df: int = Field(default=9, ge=1, le=10000)
    kernel_nu: Literal[0.5, 1.5, 2.5] = 2.5
    trend: bool = False  # add a linear-trend kernel term beside the Matern one
    length_scale_bounds: Annotated[tuple[float, float], Strict(False)] = (0.3, 100.0)  # coded units (the box is 2 wide); a TOML array
    restarts: int = Field(default=4, ge=0, le=50)
    candidates: int = Field(default=2048, ge=64, le=65536)
    # where the calibration candidate is sought: on one path fixed by the initial runs ("path": the
    # line through the prior along the searched factors' main effects, clipped to the box, corner to
    # corner), or anywhere on the searched slice ("box")
    search: Literal["box", "path"] = "path"
    # how much more the set's placement weighs than its verification where the budget is split:
    # the search goes on while some j more runs lower N_j / (S_j P_j^w), P_j = P(|f - T| < m)
    # (docs/study.md: 1 -> sd 2 deg accuracy 0.872 -> 0.883, sd 5 deg 0.894 -> 0.914, sd 5 deg
    # verified 0.811 -> 0.797, sd 0.25 deg median 27 -> 29 runs)
    placement_weight: float = Field(default=0.0, ge=0.0, le=4.0)
    # the seed variance the stop rule averages over: its profile marginal likelihood over the shape
    # hyperparameters ("profile", the default since the eleventh session), or the white noise's chi2
    # posterior with the REML correction n / (n - tr H) ("corrected", the default before).
    # docs/study.md, with the revised set after a failed verification, 480 studies a noise level:
    # sd 0.25 deg median 25 runs (corrected 27-29); sd 2 deg accuracy / verified 0.931 / 0.810
    # (0.927 / 0.833); sd 5 deg 0.910 / 0.804 (0.921 / 0.806)
    noise_posterior: Literal["corrected", "profile"] = "profile"
    # the verification's first runs check the seed noise the search measured: where their spread is
    # too wide for it (posterior predictive p below this level), they go back to the search as
    # replicates of the tested set, untested, and the next set is verified at seeds after them
    # (once a study; 0: never). A GP that reads seed noise as shape stops early and sure of a set
    # that is off, and would spend the rest of the budget on a verification that fails
    noise_check: float = Field(default=0.05, ge=0.0, lt=0.5)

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


def log_within(post: Posterior, target: float, margin: float) -> np.ndarray:
    """log P(|f - target| < margin), accurate far in the tails (where P itself underflows):
    log(Phi(a) - Phi(b)) = log Phi(a) + log1p(-Phi(b) / Phi(a)), by survival functions above."""
    a = (target + margin - post.mean) / post.sd
    b = (target - margin - post.mean) / post.sd
    above = b > 0  # the whole band below the mean: the upper tail
    with np.errstate(divide="ignore", invalid="ignore"):
        near = np.where(above, stats.norm.logsf(b), stats.norm.logcdf(a))
        far = np.where(above, stats.norm.logsf(a), stats.norm.logcdf(b))
        out = near + np.log1p(-np.exp(far - near))
    return np.maximum(np.nan_to_num(out, nan=-1e10, neginf=-1e10), -1e10)


# --- the chance that the budget left ends verified and within the placement margin ---------------

# the verification is one look at every run left where the sequential plan expects to take at least
# this share of them anyway: its early looks would save few runs and cost power (Pocock's nominal
# level at 3-4 looks is ~0.02 against 0.05; Monte Carlo at sd 2, +-1.6 deg, 24 runs, the set's
# offset ~N(0, 0.5): pass 0.855 with one look, 0.817 from a first look at 11 runs, 0.782 from 5)
ONE_LOOK_SHARE = 2.0 / 3.0
# the cheapest split may stop the search short of `probability`, never below this share of it
# unless no further search can raise the chance at all (tuning set, sd 2, +-2 deg, 10 seeds: the
# cheapest split alone stopped at S ~ 0.75, 42 runs, 0.8 of the sets within +-1 deg)
BALANCED_FLOOR = 0.95
NOISE_QUANTILES = (0.1, 0.3, 0.5, 0.7, 0.9)  # the seed variance's posterior, averaged over these
# noise_posterior = "profile": the grid, log multiples of the fitted white noise from 0.1 to 30
PROFILE_GRID = np.linspace(math.log(0.1), math.log(30.0), 25)
_LEGENDRE = np.polynomial.legendre.leggauss(16)


def tost_pass_probability(bias: np.ndarray, runs: int, noise_sd: float, margin: float, alpha: float) -> np.ndarray:
    """P(a TOST of `runs` fresh runs passes) at a true difference `bias` from the target: the mean,
    ~N(bias, sd^2 / n), must lie within +-(margin - t_{1-alpha, n-1} sd / sqrt(n)) (normal
    approximation, the sd taken as known)."""
    bias = np.asarray(bias, dtype=float)
    if runs < 2 or noise_sd <= 0:
        return (np.abs(bias) < margin).astype(float) if noise_sd <= 0 else np.zeros_like(bias)
    se = noise_sd / math.sqrt(runs)
    half = margin - float(stats.t.ppf(1 - alpha, runs - 1)) * se
    if half <= 0:
        return np.zeros_like(bias)
    return np.clip(stats.norm.cdf((half - bias) / se) - stats.norm.cdf((-half - bias) / se), 0.0, 1.0)


def success_probability(offset: float, sd: float, noise_sd: float, runs: int, placement: float, margin: float,
                        alpha: float) -> float:
    """P(|f - target| < placement and a TOST of `runs` fresh runs passes), f - target ~ N(offset, sd^2):
    the integral over the band of N(b; offset, sd^2) P_pass(b) db, taken in u = Phi((b - offset) / sd)
    (Gauss-Legendre), exact for any sd however small."""
    sd = max(float(sd), 1e-9)
    low, high = stats.norm.cdf([(-placement - offset) / sd, (placement - offset) / sd])
    if high - low <= 1e-15:
        return 0.0
    nodes, weights = _LEGENDRE
    u = np.clip(low + (high - low) * (nodes + 1.0) / 2.0, 1e-300, 1.0 - 1e-16)
    bias = offset + sd * stats.norm.ppf(u)
    return float(0.5 * (high - low) * np.sum(weights * tost_pass_probability(bias, runs, noise_sd, margin, alpha)))


def expected_verification_runs(offset: float, sd: float, noise_sd: float, margin: float, alpha: float, first: int,
                               most: int) -> float:
    """About how many runs the sequential TOST takes at a set whose true difference from the target
    is f - target ~ N(offset, sd^2): what it needs at 80 % power (`equivalence_runs_needed`) at
    the expected |difference| E|f - T| = sd sqrt(2/pi) exp(-offset^2 / 2 sd^2) + offset (1 - 2 Phi(-offset/sd)),
    within first..most (a set off by the margin or more runs to `most`)."""
    from demcal.doe import equivalence_runs_needed

    sd = max(float(sd), 1e-12)
    bias = sd * math.sqrt(2.0 / math.pi) * math.exp(-0.5 * (offset / sd) ** 2) + abs(offset) * (
        1.0 - 2.0 * float(stats.norm.cdf(-abs(offset) / sd)))
    needed = equivalence_runs_needed(noise_sd, margin, bias=max(bias, 1e-9), alpha=alpha) if noise_sd > 0 else first
    return float(min(most, max(first, needed)))


def profile_quantiles(log_multiple: np.ndarray, profile: np.ndarray, floor: float = 0.0,
                      quantiles=NOISE_QUANTILES) -> list[float]:
    """Quantiles of a variance multiple from its profile log-likelihood on a grid of log multiples:
    p(log s^2 | y) ~ exp(profile), flat in log s^2 (the Jeffreys prior), zero below `floor`; the
    CDF by the trapezoid rule, inverted linearly. Empty where no grid point lies above the floor."""
    density = np.exp(profile - np.max(profile)) * (np.exp(log_multiple) >= floor)
    if density.sum() <= 0.0:
        return []
    cdf = np.concatenate([[0.0], np.cumsum(0.5 * (density[1:] + density[:-1]) * np.diff(log_multiple))])
    cdf /= cdf[-1]
    return [math.exp(float(np.interp(p, cdf, log_multiple))) for p in quantiles]


def main_effects(X: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Main effects of every coded factor by least squares, y = b0 + sum b_j c_j, and their
    variances per unit seed variance, [(D'D)^-1]_jj (D the design with its intercept column)."""
    design = np.column_stack([np.ones(len(y)), X])
    coef = np.linalg.lstsq(design, y, rcond=None)[0]
    return coef[1:], np.diag(np.linalg.pinv(design.T @ design))[1:]


class Model:
    """A fitted GP of the angle over the coded active factors."""

    def __init__(self, X: np.ndarray, y: np.ndarray, options: Options, noise_floor_var: float = 0.0,
                 kernel=None, noise_ceiling_var: float | None = None, refit: bool = False):
        from sklearn.exceptions import ConvergenceWarning
        from sklearn.gaussian_process import GaussianProcessRegressor
        from sklearn.gaussian_process.kernels import ConstantKernel, DotProduct, Matern, WhiteKernel

        self.X, self.y = X, y
        scale = float(np.std(y)) or 1.0
        self.y_scale = scale
        if kernel is None:
            floor = max(1e-6, noise_floor_var / scale**2)
            # the white noise may not exceed what the replicates allow (their 97.5 % upper limit), nor
            # twice the whole variance of the runs; never below its floor (bounds in units of var(y))
            ceiling = 2.0 if noise_ceiling_var is None else noise_ceiling_var / scale**2
            ceiling = max(ceiling, 4.0 * floor)
            shape = ConstantKernel(1.0, (1e-2, 1e2)) * Matern(
                length_scale=np.ones(X.shape[1]), length_scale_bounds=options.length_scale_bounds, nu=options.kernel_nu)
            if options.trend:  # + a linear trend (Bayesian linear regression): every run informs the slopes
                shape = shape + ConstantKernel(0.1, (1e-4, 1e2)) * DotProduct(sigma_0=1.0, sigma_0_bounds="fixed")
            kernel = shape + WhiteKernel(float(np.clip(0.1, 1.5 * floor, 0.5 * ceiling)), (floor, ceiling))
            optimizer, restarts = "fmin_l_bfgs_b", options.restarts
        else:  # a given kernel as it is, or (refit) its free hyperparameters fitted from it
            optimizer, restarts = ("fmin_l_bfgs_b" if refit else None), 0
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

    @property
    def residual_df(self) -> float:
        """Degrees of freedom of the white noise: n - tr(H), H = K_f (K_f + s^2 I)^-1 the hat
        matrix, so tr(H) = n - s^2 tr((K_f + s^2 I)^-1) (the effective number of parameters)."""
        from scipy.linalg import solve_triangular

        inverse_factor = solve_triangular(self.gp.L_, np.eye(len(self.y)), lower=True)
        return float(self.kernel.k2.noise_level) * float(np.sum(inverse_factor**2))

    def noise_profile(self, multiples: np.ndarray) -> np.ndarray:
        """log p(y | s^2) at s^2 = each multiple of the fitted white noise, the shape hyperparameters
        refitted at each (from the fit's; the profile marginal likelihood of the seed variance)."""
        from sklearn.gaussian_process.kernels import WhiteKernel

        fitted = float(self.kernel.k2.noise_level)
        return np.array([Model(self.X, self.y, None, refit=True, kernel=self.kernel.k1 + WhiteKernel(
            max(fitted * float(m), 1e-12), "fixed")).gp.log_marginal_likelihood_value_ for m in multiples])

    def with_noise(self, noise_var: float) -> "Model":
        """The same shape kernel with the white noise fixed at noise_var (deg^2)."""
        from sklearn.gaussian_process.kernels import WhiteKernel

        kernel = self.kernel.k1 + WhiteKernel(max(noise_var, 1e-12) / self.y_scale**2, "fixed")
        return Model(self.X, self.y, None, kernel=kernel)

    def conditioned(self, Z: np.ndarray) -> "Model":
        """The same kernel, the pending points added at their predicted mean (kriging believer)."""
        if len(Z) == 0:
            return self
        Z = np.atleast_2d(Z)
        return Model(np.vstack([self.X, Z]), np.concatenate([self.y, self.posterior(Z).mean]), None, kernel=self.kernel)

    def variance_reduction(self, at: np.ndarray, Z: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
        """How much one more run at each z lowers the posterior variance of f(at):
        cov(f(at), f(z))^2 / (var f(z) + noise); with several points `at` and `weights`, the
        weighted sum of those reductions."""
        k1 = self.kernel.k1  # the noise-free part
        Xt = self.gp.X_train_
        L = self.gp.L_
        from scipy.linalg import solve_triangular

        a = np.atleast_2d(at)
        va = solve_triangular(L, k1(Xt, a), lower=True)
        vz = solve_triangular(L, k1(Xt, Z), lower=True)
        cov = k1(a, Z) - va.T @ vz
        var_z = k1.diag(Z) - np.sum(vz**2, axis=0)
        noise = float(self.kernel.k2.noise_level)
        return (weights @ cov**2 if weights is not None else cov[0] ** 2) / (np.maximum(var_z, 0.0) + noise)


class Strategy(_Strategy):
    name = "surrogate"
    Options = Options
    default_test = "equivalence"
    stages = ("screening", STAGE)

    def __init__(self, core, options: Options):
        super().__init__(core, options)
        self._used = 0
        self._design: VerificationDesign | None = None
        self._checks: list[dict[str, Any]] = []  # verifications stopped at their noise check, in order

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

    def search_again(self, verification: VerificationRecord) -> Calibration:
        """The search replayed from its stored runs to the stop it made, where the noise check's
        runs (fresh seeds at the tested set) join the model as its replicates; the search goes on
        from there with the seed noise they measured, and stops again (no second check)."""
        figures = verification.noise_check or {}
        self._checks.append({"params": dict(verification.params), "values": list(verification.values_deg),
                             "points": [p.point for p in verification.points],
                             "seeds": [r.seed for p in verification.points for r in p.runs],
                             "reason": verification.decisions[-1].reason, "p": figures.get("p"),
                             "sd_deg": figures.get("sd_deg")})
        return self.calibrate()

    def verification_design(self) -> VerificationDesign | None:
        """Planned at the end of the search: the first look at the verification floor (what a TOST
        needs at 80 % power for a set on the target at the lowest seed sd still plausible), and one
        look at every run left where the sequential plan is expected to take most of them anyway."""
        return self._design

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
        self._prior = prior
        batch = self._batch_size()
        candidates = self._candidates(prior)
        effects = main_effects(X, y)  # of the initial runs: the path's direction, a recruit's evidence
        laid = self._path(prior, effects[0]) if opt.search == "path" else None
        path, direction = laid if laid is not None else (None, None)
        sought = candidates if path is None else path
        self._where = "" if path is None else " on the search path"
        sequence: list[dict[str, Any]] = []
        iterations: list[dict[str, Any]] = []
        planned = {r.point: r for r in core.stored_runs(STAGE)}  # what a killed study had planned
        next_point = 1
        decisions = list(initial_decisions)
        decisions.append(Decision("placement margin", margin, (
            f"+-{margin:g} deg: " + ("set in the config (strategy.margin_deg)" if opt.margin_deg else
                                     f"half the verification margin {verification_margin:g} deg; the other half "
                                     "is left to the verification mean's CI"))))
        if path is not None:
            ends = {"from": self._actual(path[0]), "to": self._actual(path[-1])}
            decisions.append(Decision("search path", {"direction": dict(zip(active, direction.tolist())), **ends}, (
                "the candidate is sought on one path, fixed by the initial runs: the line through the prior along "
                "the searched factors' main effects (least squares; coded direction "
                + ", ".join(f"{n} {v:+.3g}" for n, v in zip(active, direction)) + "), clipped to the box, from "
                "the corner they predict lowest (" + ", ".join(f"{n} {v:g}" for n, v in ends["from"].items())
                + ") to the one they predict highest (" + ", ".join(f"{n} {v:g}" for n, v in ends["to"].items())
                + "); it crosses the target wherever the box reaches it, and its runs pin down one crossing "
                "instead of spreading along the whole target contour")))
        elif opt.search == "path":
            decisions.append(Decision("search path", None, (
                "the initial runs show no main effect of the searched factors to lay a path along; the candidate "
                "is sought over the whole box")))
        decisions.append(Decision("batch size", batch, (
            ("set in the config (strategy.batch)" if opt.batch else f"the executor runs {batch} at once")
            + "; kept for the whole study (stored), so a resumed study plans the same batches")))
        stop_reason, stop_kind = "", ""
        pending = list(self._checks)  # (replayed) a verification stopped at its noise check, at this stop
        while True:
            if stop_kind:  # the stop the noise check's runs return to: they join as replicates of its set
                X, y = self._take_check(pending.pop(0), X, y, best, sequence, iterations, decisions, stop_reason)
                stop_kind = stop_reason = ""
            model = self._fit(X, y)
            on_slice = len(y) - initial_count
            measured = self._replicates(X, y)[1] >= MIN_REPLICATE_DF or opt.batch == 1 and on_slice >= 2 * MIN_SEQUENTIAL
            ready = on_slice >= MIN_SEQUENTIAL and measured
            best = self._candidate(model, sought, target, margin, prior, refine=path is None)
            if path is not None and ready and best["probability"] < PATH_MISSES:
                box = self._candidate(model, candidates, target, margin, prior)
                if box["probability"] >= max(BOX_REACHES, 10.0 * best["probability"]):
                    # the main effects laid the path where the target is not (an interaction, a
                    # curvature): the box holds settings the model puts on target; search there
                    decisions.append(Decision("search path", "left for the box", (
                        f"after {self._used} runs no setting on the path is likely within +-{margin:g} deg of "
                        f"{target:g} deg (best P = {best['probability']:.3g}, predicted {best['mean']:.3f} +- "
                        f"{best['sd']:.3f} deg), while the box holds one at P = {box['probability']:.3f} (predicted "
                        f"{box['mean']:.3f} deg): the response is not what the main effects say along the path, "
                        "so the rest of the search is over the whole searched slice")))
                    path, sought, self._where, best = None, candidates, "", box
            probe = None
            # (factors the user named in screening.significant are the searched ones: none joins them)
            # (and only where the initial runs outnumber the main-effects model's terms)
            if ready and opt.inputs == "significant" and cfg.screening.significant is None \
                    and initial_count > len(names) + 1:
                recruit = self._recruit(model, sought, candidates, effects, target)
                if recruit is not None:
                    name, probe, start, reason = recruit
                    j = names.index(name)
                    self.active = active = [n for n in names if n in active or n == name]
                    held_at = fixed.pop(name)
                    # the runs so far had it at its held level: every row names every searched factor
                    for row in sequence:
                        row["params"][name] = held_at
                        row["coded"][name] = self._coded_value(name, held_at)
                    self._search = np.array([names.index(n) for n in active])
                    prior[j] = self._coded_value(name, opt.prior.get(name, cfg.factor(name).middle))
                    candidates = self._candidates(prior)
                    if path is not None:  # the path goes on from its nearest setting along the new factor
                        steps = np.linspace(0.0, 1.0, 257)[1:, None]
                        path = np.vstack([path, np.round(start[None, :] + steps * (probe - start)[None, :], 9)])
                        sought = path
                    else:
                        sought = candidates
                    decisions.append(Decision("recruited factor", {name: self._actual_value(name, probe[j])}, reason))
                    best = self._candidate(model, sought, target, margin, prior, refine=path is None)
            noise_sd = math.sqrt(model.noise_var)
            left = opt.max_runs - self._used
            outlook = self._outlook(model, best, X, y, left, batch, target, margin, verification_margin)
            reserve = outlook["floor"]
            iterations.append({"batch": len(iterations) + 1, "runs_used": self._used, "noise_sd_deg": noise_sd,
                               "predicted_deg": best["mean"], "posterior_sd_deg": best["sd"],
                               "probability": best["probability"], "params": self._actual(best["x"]),
                               "length_scales": dict(zip(names, model.length_scales.tolist())),
                               "success_probability": outlook["now"], "success_after_search": outlook["later"],
                               "search_runs_planned": outlook["more"], "verification_runs": outlook["runs"],
                               "runs_per_verified_now": outlook["cost_now"],
                               "runs_per_verified_after_search": outlook["cost_later"],
                               "noise_sd_nodes_deg": outlook["noise_sd"]})
            if probe is None and ready and outlook["now"] >= opt.probability:
                stop_kind = "reached"
                stop_reason = (f"P(|angle - {target:g}| < {margin:g} deg and the verification passes with the "
                               f"{outlook['runs']} runs left) = {outlook['now']:.3f} >= {opt.probability} at the "
                               f"candidate (predicted {best['mean']:.3f} +- {best['sd']:.3f} deg, P within the "
                               f"placement margin {best['probability']:.3f}) after {self._used} runs")
                if pending:
                    continue
                break
            # only once the seed noise is measured: an early model that explains noise as shape
            # can put the whole box on one side of the target by mistake
            reach = self._reachable(model, candidates, target, y) if ready and probe is None else None
            if reach is not None:
                stop_kind, stop_reason = "unreachable", reach
                break
            # (with no chance at all, now or later, the search goes on to the budget, which says what it would take)
            if probe is None and ready and outlook["more"] == 0 and outlook["now"] >= 1e-3 and (
                    outlook["now"] >= BALANCED_FLOOR * opt.probability or outlook["now"] >= outlook["later"]):
                stop_kind = "balanced"
                later = (f"at least {outlook['cost_later']:.0f} after more search" if math.isfinite(outlook["cost_later"])
                         else "and more search would leave the verification too few runs to pass")
                stop_reason = (f"more search would cost more runs than it saves: P(|angle - {target:g}| < {margin:g} deg "
                               f"and the verification passes) = {outlook['now']:.3f} now (at most {outlook['later']:.3f} "
                               f"after more search, at the measured seed sd {noise_sd:.3g} deg), so one verified "
                               f"calibration costs about {outlook['cost_now']:.0f} runs (runs so far + the "
                               f"verification's ~{outlook['expected_verification_runs']:.0f}, over that chance) now, "
                               f"{later}; after {self._used} runs")
                if pending:
                    continue
                break
            if not ready:
                # the floor rests on the measured seed sd: before replicates measure it, a GP of a
                # dozen runs (most of them explained by the shape) inflates it by its REML
                # correction n / (n - tr H) -- measured: 4.3 deg against a true ~2.4 after 14 runs,
                # a floor of 53 runs, and a study stopped on "budget" at its first batch
                reserve = min(reserve, cfg.verification.runs)
            room = left - reserve
            if room <= 0:
                stop_kind = "budget"
                stop_reason = self._budget_message(best, outlook, margin, verification_margin)
                break
            q = min(batch, room)
            points, reasons = self._plan_batch(model, best, sought, target, margin, q, next_point, planned, probe)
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
        # (a target out of the box's reach keeps the default looks: their first can end a hopeless verification)
        self._design = self._verification_design(outlook, left, stop_kind, batch) \
            if measured and stop_kind != "unreachable" else None
        calibrated = {**fixed, **self._actual(best["x"])}
        calibrated = {n: calibrated[n] for n in names}
        contour = self._contour_ranges(model, candidates, target, margin)
        uncertainty = {"seed_sd_deg": noise_sd, "posterior_sd_deg": best["sd"], "predicted_deg": best["mean"],
                       "probability": best["probability"], "margin_deg": margin, "stop": stop_kind,
                       "contour_ranges": contour["ranges"], "contour_fraction": contour["fraction"],
                       "runs_used": self._used, "verification_reserve": reserve,
                       "success_probability": outlook["now"], "verification_runs_left": outlook["runs"]}
        decisions.append(Decision("stop", stop_kind, stop_reason))
        decisions.append(Decision("calibrated set", self._actual(best["x"]), (
            f"the setting most likely within +-{margin:g} deg of {target:g} deg near the prior (P = "
            f"{best['probability']:.3f}): predicted {best['mean']:.3f} deg, "
            f"posterior sd {best['sd']:.3f} deg, seed sd {noise_sd:.3g} deg; along the target contour inside the box "
            + (", ".join(f"{n} {lo:.4g}..{hi:.4g}" for n, (lo, hi) in contour["ranges"].items())
               if contour["ranges"] else "no setting is predicted within the margin"))))
        core.log(f"surrogate: {stop_reason}")
        summary = {"params": calibrated, "active": active, "fixed": fixed, **uncertainty,
                   "model": self._model_summary(model), "grids": self._grids(model, best["x"], target)}
        self._save(sequence, iterations, decisions, summary, status="done")
        # what `revise` needs if the verification fails: the runs, and the settings, margin and
        # prior the candidate was sought with
        self._searched = {"X": X, "y": y, "sought": sought, "candidates": candidates, "margin": margin,
                          "prior": prior, "refine": path is None, "sequence": sequence,
                          "iterations": iterations, "decisions": decisions, "summary": summary}
        return Calibration(params=calibrated, calibrated=tuple(active), predicted_deg=best["mean"],
                           uncertainty=uncertainty, runs_used=self._used, decisions=tuple(decisions))

    def revise(self, calibration: Calibration, verification: VerificationRecord) -> Calibration | None:
        """The verification's runs at the tested set (fresh seeds) join the model, and the candidate
        is chosen again as the search chose it. A failed verification measured the tested set's
        angle better than any run before it (its n runs give the mean to seed sd / sqrt(n)), so the
        model that has seen them knows how far off that set is and which way to move. The revised
        set is reported as the calibrated one, not verified (the verification's verdict stays the
        tested set's); None where the model still picks the tested set."""
        from threadpoolctl import threadpool_limits

        from demcal.doe import equivalence_runs_needed
        from demcal.doe.verify import NEVER_ENOUGH_RUNS

        searched, target, names = self._searched, self.core.target, self.names
        margin, verification_margin = searched["margin"], self.cfg.margin_deg
        tested = self._coded(verification.params, names)
        values = np.asarray(verification.values_deg, dtype=float)
        X = np.vstack([searched["X"], np.repeat(tested[None, :], len(values), axis=0)])
        y = np.append(searched["y"], values)
        with threadpool_limits(limits=1):
            model = self._fit(X, y)
            best = self._candidate(model, searched["sought"], target, margin, searched["prior"],
                                   refine=searched["refine"])
        if np.allclose(best["x"], tested, atol=1e-6):
            return None
        with threadpool_limits(limits=1):
            at_tested = model.posterior(tested[None, :])
            contour = self._contour_ranges(model, searched["candidates"], target, margin)
        noise_sd = math.sqrt(model.noise_var)
        p_tested = float(within(at_tested, target, margin)[0])
        needed = equivalence_runs_needed(noise_sd, verification_margin, bias=best["mean"] - target,
                                         alpha=self.cfg.verification.alpha)
        revised = {**self.fixed, **self._actual(best["x"])}
        revised = {n: revised[n] for n in names}
        reason = (
            f"the verification's {len(values)} runs at fresh seeds average {values.mean():.3f} deg at the tested set, "
            f"which is not verified. With them the model puts the tested set at {float(at_tested.mean[0]):.3f} +- "
            f"{float(at_tested.sd[0]):.3f} deg (P within +-{margin:g} deg of {target:g} deg: {p_tested:.3f}) and the "
            "setting " + ", ".join(f"{n} {v:.4g}" for n, v in self._actual(best["x"]).items())
            + f" at {best['mean']:.3f} +- {best['sd']:.3f} deg (P {best['probability']:.3f}, seed sd {noise_sd:.3g} deg): "
            "that is the calibrated set reported, NOT verified -- "
            + (f"a TOST within +-{verification_margin:g} deg needs about {needed} fresh-seed runs at it (80 % power)"
               if needed < NEVER_ENOUGH_RUNS else
               f"the model does not expect it within +-{verification_margin:g} deg either")
            + "; the verification's verdict stays the tested set's")
        decision = Decision("revised set", self._actual(best["x"]), reason)
        self.core.log(f"surrogate: {reason}")
        uncertainty = {**calibration.uncertainty, "seed_sd_deg": noise_sd, "posterior_sd_deg": best["sd"],
                       "predicted_deg": best["mean"], "probability": best["probability"],
                       "contour_ranges": contour["ranges"], "contour_fraction": contour["fraction"],
                       "revised": True, "tested_params": dict(verification.params),
                       "tested_predicted_deg": float(at_tested.mean[0]),
                       "tested_posterior_sd_deg": float(at_tested.sd[0]), "tested_probability": p_tested,
                       "verification_runs_to_decide": needed if needed < NEVER_ENOUGH_RUNS else None}
        decisions = [*searched["decisions"], decision]
        self._save(searched["sequence"], searched["iterations"], decisions, {
            **searched["summary"], **uncertainty, "params": revised, "model": self._model_summary(model),
            "grids": self._grids(model, best["x"], target)}, status="done")
        return Calibration(params=revised, calibrated=calibration.calibrated, predicted_deg=best["mean"],
                           uncertainty=uncertainty, runs_used=calibration.runs_used,
                           decisions=(*calibration.decisions, decision))

    def _take_check(self, check: dict[str, Any], X: np.ndarray, y: np.ndarray, best: dict[str, Any],
                    sequence: list, iterations: list, decisions: list, stop_reason: str) -> tuple[np.ndarray, np.ndarray]:
        """A verification's noise-check runs (fresh seeds at the set the search had stopped at) join
        the runs as its replicates, counted in the budget; the search goes on from that stop."""
        names, active = self.names, self.active
        coded = self._coded(check["params"], names)
        values = np.asarray(check["values"], dtype=float)
        points = check["points"]
        sequence.append({"point": f"V{points[0]}-{points[-1]}", "batch": len(iterations),
                         "params": {n: check["params"][n] for n in active},
                         "coded": {n: float(coded[names.index(n)]) for n in active}, "kind": "noise check",
                         "reason": "verification runs stopped at the noise check: replicates of the set the search "
                                   "had stopped at", "angles_deg": values.tolist(), "predicted_deg": best["mean"],
                         "predicted_sd_deg": best["sd"], "seeds": list(check["seeds"]),
                         "status": ["finished"] * len(values)})
        decisions.append(Decision("search again", len(values), (
            f"the search had stopped ({stop_reason}); {check['reason']}")))
        self._used += len(values)
        return np.vstack([X, np.repeat(coded[None, :], len(values), axis=0)]), np.append(y, values)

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

    def _replicates(self, X: np.ndarray, y: np.ndarray) -> tuple[float, int]:
        """(pooled within-point sum of squares, its degrees of freedom) over repeated settings, and
        the seed sd measured beforehand (`seed_sd_deg`, `seed_sd_df`) as that many more."""
        groups: dict[tuple, list[float]] = {}
        for row, value in zip(X, y):
            groups.setdefault(tuple(np.round(row, 9)), []).append(float(value))
        ss = sum(float(np.sum((np.array(v) - np.mean(v)) ** 2)) for v in groups.values() if len(v) > 1)
        df = sum(len(v) - 1 for v in groups.values() if len(v) > 1)
        if self.options.seed_sd_deg is not None:  # s^2 df of the earlier measurement
            ss += self.options.seed_sd_df * self.options.seed_sd_deg**2
            df += self.options.seed_sd_df
        return ss, df

    def _noise_floor(self, X: np.ndarray, y: np.ndarray) -> float:
        """A lower limit of the seed variance from repeated settings (0 without replicates): the
        median of its sampling distribution, s^2_pooled * chi2_{0.5, df} / df. Without it a GP with
        few runs in many dimensions explains seed noise as shape and grows overconfident (measured:
        half the true seed sd at 2 deg noise, and calibrations 1.2-1.6 deg off, stopped as sure)."""
        ss, df = self._replicates(X, y)
        if df < 1 or ss <= 0:
            return 0.0
        return ss / df * float(stats.chi2.ppf(0.5, df)) / df

    def _noise_ceiling(self, X: np.ndarray, y: np.ndarray) -> float | None:
        """An upper limit of the seed variance from repeated settings (None with fewer than 2
        degrees of freedom): the 97.5 % limit s^2_pooled df / chi2_{0.025, df}. Above it the white
        noise would be explaining factor effects as seed noise, which the replicates rule out."""
        ss, df = self._replicates(X, y)
        if df < MIN_REPLICATE_DF or ss <= 0:
            return None
        return ss / float(stats.chi2.ppf(0.025, df))

    def _fit(self, X: np.ndarray, y: np.ndarray) -> Model:
        return Model(X, y, self.options, noise_floor_var=self._noise_floor(X, y),
                     noise_ceiling_var=self._noise_ceiling(X, y))

    # --- the stop rule: what the budget left can still give -------------------------------------------

    def _noise_nodes(self, model: Model, X: np.ndarray, y: np.ndarray) -> list[float]:
        """Seed variances the stop rule averages over: the 0.1, 0.3, ..., 0.9 quantiles of the
        variance's posterior, s^2 df / chi2_df (Jeffreys prior), with s^2 the model's white noise
        and df its residual degrees of freedom, n - tr(H) (H the GP's hat matrix), or the
        replicates' if more. The white noise is learned from every run, not from the replicates
        alone: a few replicate pairs (2 degrees of freedom leave the sd uncertain by a factor of
        3) would make the rule hopeless at any noise; a handful of runs, most explained by the
        shape, leaves it appropriately unsure."""
        if self.options.noise_posterior == "profile":
            return self._profile_nodes(model, X, y)
        df = max(model.residual_df, float(self._replicates(X, y)[1]))
        if df < 1.0:
            return [model.noise_var]
        # the maximum-likelihood white noise divides the residual sum of squares by about n, an
        # unbiased one by n - tr(H) (the REML correction; measured on the tuning set at sd 2:
        # the ML seed sd had a median of 1.4 deg, the stop rule sure of sets 1-1.5 deg off)
        unbiased = model.noise_var * len(model.y) / max(model.residual_df, 1.0)
        return [unbiased * df / float(stats.chi2.ppf(1.0 - p, df)) for p in NOISE_QUANTILES]

    def _profile_nodes(self, model: Model, X: np.ndarray, y: np.ndarray) -> list[float]:
        """The same quantiles of the seed variance's posterior from its profile marginal likelihood
        (`profile_quantiles`), on a grid of 0.1-30 x the fitted white noise, above the replicates'
        floor. It carries the seed noise's uncertainty without the REML factor: a quiet model's sd
        is not inflated 1.5-2x, but a GP that reads noise as shape is trusted as readily (docs/study.md)."""
        floor = self._noise_floor(X, y) / max(model.noise_var, 1e-300)
        quantiles = profile_quantiles(PROFILE_GRID, model.noise_profile(np.exp(PROFILE_GRID)), floor)
        return [model.noise_var * q for q in quantiles] if quantiles else [model.noise_var]

    def _plausible_low_noise_var(self, model: Model, X: np.ndarray, y: np.ndarray) -> float:
        """The 10 % quantile of the seed variance's posterior about the learned white noise s^2:
        s^2 df / chi2_{0.9, df}, df = the residual or replicate degrees of freedom, whichever is more."""
        df = max(model.residual_df, float(self._replicates(X, y)[1]))
        if df < 1.0:
            return model.noise_var
        return model.noise_var * df / float(stats.chi2.ppf(0.9, df))

    def _verification_cap(self) -> int:
        """The most runs the verification may take (beside the strategy's budget)."""
        cfg = self.cfg
        if cfg.verification_test != "equivalence":
            return cfg.verification.runs
        return cfg.verification.max_runs if cfg.verification.max_runs is not None else 10**9

    def _verification_floor(self, noise_sd: float, verification_margin: float) -> int:
        """The fewest runs the search leaves for the verification: what a TOST needs at the
        measured seed sd for a set right on the target (80 % power), within verification.runs and
        its cap -- the search never spends the budget a verification needs."""
        from demcal.doe import equivalence_runs_needed

        cfg = self.cfg
        if cfg.verification_test != "equivalence":
            return cfg.verification.runs
        needed = equivalence_runs_needed(noise_sd, verification_margin, bias=0.0,
                                         alpha=self._nominal_alpha(max(cfg.verification.runs, 30)))
        return int(min(self._verification_cap(), max(cfg.verification.runs, needed)))

    def _verification_design(self, outlook: dict[str, Any], left: int, stop_kind: str = "",
                             batch: int = 1) -> VerificationDesign | None:
        """The verification's plan from the last outlook (seed sd measured by replicates), with the
        noise check on its first runs where the budget left could search again."""
        design = self._looks_design(outlook, left)
        check = self._noise_check(outlook, left, stop_kind, batch, design)
        return design if design is None or check is None else replace(design, check=check)

    def _noise_check(self, outlook: dict[str, Any], left: int, stop_kind: str, batch: int,
                     design: VerificationDesign | None) -> NoiseCheck | None:
        """The check of the seed noise on the verification's runs so far (first after as many as the
        verification floor, rounded up to whole batches), once a study, after a stop the search made
        sure of its set ("reached", "balanced"), while the runs left hold one more batch of search
        and another verification floor."""
        level = self.options.noise_check
        if design is None or level <= 0 or self._checks or stop_kind not in ("reached", "balanced"):
            return None
        runs = max(self.cfg.verification.runs, outlook["floor"])
        runs = min(int(math.ceil(runs / batch) * batch), design.first)
        keep = int(outlook["floor"] + batch)
        if left - runs < keep:
            return None
        return NoiseCheck(runs=int(runs), noise_sd_deg=tuple(float(v) for v in outlook["noise_sd"]), level=level,
                          keep=keep, reason=("A model that reads seed noise as shape is sure of a set too soon; the "
                                             "runs left after these search again with the noise they measure"))

    def _looks_design(self, outlook: dict[str, Any], left: int) -> VerificationDesign | None:
        """The verification's first look and number of looks."""
        if self.cfg.verification_test != "equivalence" or left <= 0:
            return None
        first = int(min(max(self.cfg.verification.runs, outlook["floor"]), left))
        if outlook["one_look"]:
            return VerificationDesign(first=int(outlook["runs"]), looks=1, reason=(
                f"one look at all {outlook['runs']} runs left: at the seed sd the search measured and the set's "
                f"posterior, the sequential TOST is expected to take ~{outlook['expected_verification_runs_sequential']:.0f} "
                f"of them anyway (at least {ONE_LOOK_SHARE:.0%}), so its earlier looks would save few runs and cost "
                f"power (a single TOST at alpha = {self.cfg.verification.alpha:g} instead of every look at a smaller "
                "nominal level)"))
        return VerificationDesign(first=first, looks=self.cfg.verification.looks, reason=(
            f"the first look after {first} runs: at the lowest seed sd still plausible "
            f"({outlook['low_noise_sd']:.3g} deg, the learned sd's 10 % quantile), a TOST of fewer runs would pass even a "
            "set right on the target less than 80 % of the time, so an earlier look would spend error with little "
            "power"))

    def _nominal_alpha(self, runs: int, first_look: int | None = None) -> float:
        """The level each look of the verification tests at, were it given `runs` runs at most and
        its first look at `first_look` runs (default verification.runs): `run_verification`'s plan,
        verification.looks looks spending verification.alpha."""
        from demcal.doe.sequential import SequentialPlan

        v = self.cfg.verification
        if self.cfg.verification_test != "equivalence":
            return v.alpha
        first = min(max(v.runs, first_look or 0), max(2, runs))
        return SequentialPlan.make(first, max(first, runs), v.looks, v.alpha).nominal_alpha

    def _outlook(self, model: Model, best: dict[str, Any], X: np.ndarray, y: np.ndarray, left: int, batch: int,
                 target: float, margin: float, verification_margin: float) -> dict[str, Any]:
        """The chance that the study ends with its set within the placement margin m AND verified
        (a TOST within +-M at fresh seeds), if the search stops now -- every run left goes to the
        verification -- or after j more search runs (j = batch, 2 batch, ...):

          now  = E[1{|f - T| < m} P_pass(f - T; n = left)],  f ~ N(mu, s^2) at the candidate,
          j    = E[1{|f - T| < m} P_pass(f - T; n = left - j)],  f ~ N(T, s_j^2), 1/s_j^2 = 1/s^2 + j/tau^2

        (after more search the candidate is re-chosen on the target with the smaller sd that j
        more runs there would give), each averaged over the seed-noise nodes. A study that ends
        unverified is run again, so one verified calibration costs N_j / S_j runs, N_j = the runs
        so far + j + the verification's expected runs (`expected_verification_runs`). The search
        goes on while some j costs less than stopping now: the budget is split between search and
        verification by the measured seed sd and the TOST's need, not by a fixed share."""
        cfg = self.cfg
        cap = self._verification_cap()
        nodes = self._noise_nodes(model, X, y)
        # the floor, a hard reserve, at the lowest seed sd still plausible: the learned one's 10 %
        # posterior quantile, s^2 df / chi2_{0.9, df}. The noise's uncertainty belongs in S, where it
        # is averaged, not in the reserve: a floor at the nodes' median (1.7-2x the learned sd after
        # 14-16 runs) or at the learned sd of two unlucky replicate pairs (4.1 deg, true ~2.4) took
        # every run left and stopped the search at its first or second batch
        low_sd = math.sqrt(self._plausible_low_noise_var(model, X, y))
        floor = self._verification_floor(low_sd, verification_margin)
        equivalence = cfg.verification_test == "equivalence"
        horizon = list(range(0, max(0, left - floor) + 1, max(1, batch))) or [0]
        value = np.zeros(len(horizon))
        verifying = np.zeros(len(horizon))
        x = best["x"][None, :]
        first = max(cfg.verification.runs, floor) if equivalence else cfg.verification.runs  # the first look
        single = np.zeros(len(horizon), dtype=bool)
        placed = np.zeros(len(horizon))  # P(|f - T| < m) after j more search runs
        sequential_runs = np.zeros(len(horizon))
        states = []  # (offset, spread, tau) of f - target at each seed-noise node, for each j
        for var in nodes:
            fixed = model if len(nodes) == 1 else model.with_noise(var)
            post = fixed.posterior(x)
            mu, sd, tau = float(post.mean[0]), float(post.sd[0]), math.sqrt(var)
            states.append([(mu - target, sd, tau) if j == 0 else (0.0, 1.0 / math.sqrt(1.0 / sd**2 + j / var), tau)
                           for j in horizon])
        for i, j in enumerate(horizon):
            runs = min(max(left - j, 0), cap)
            placed[i] = np.mean([float(within(Posterior(np.array([o]), np.array([s])), 0.0, margin)[0])
                                 for o, s, _ in (st[i] for st in states)])
            if not equivalence:  # the t-test decides: the placement alone
                value[i] = placed[i]
                verifying[i] = min(first, runs)
                continue
            # the sequential plan's expected runs, each look at its nominal level; where they are
            # most of the runs left anyway, one look at them all (level alpha) is the stronger test
            level = self._nominal_alpha(runs, first)
            expected = np.mean([expected_verification_runs(o, s, t, verification_margin, level, min(first, runs), runs)
                                for o, s, t in (st[i] for st in states)])
            sequential_runs[i] = expected
            single[i] = runs > first and expected >= ONE_LOOK_SHARE * runs
            if single[i]:
                level, expected = cfg.verification.alpha, float(runs)
            value[i] = np.mean([success_probability(o, s, t, runs, margin, verification_margin, level)
                                for o, s, t in (st[i] for st in states)])
            verifying[i] = expected
        # a study that ends unverified is run again: the runs one verified calibration costs are
        # N / S, N = the runs so far + j more search runs + the verification's expected runs
        # (with placement_weight w: N / (S P^w), the placement counted once more per unit of w)
        cost = (self._used + np.array(horizon) + verifying) / np.maximum(
            value * placed ** self.options.placement_weight, 1e-9)
        later = float(np.max(value[1:])) if len(value) > 1 else 0.0
        return {"now": float(value[0]), "later": later, "more": int(horizon[int(np.argmin(cost))]),
                "runs": int(min(left, cap)), "floor": floor, "one_look": bool(single[0]), "cost_now": float(cost[0]),
                "cost_later": float(np.min(cost[1:])) if len(cost) > 1 else math.inf,
                "expected_verification_runs": float(verifying[0]),
                "expected_verification_runs_sequential": float(sequential_runs[0]), "low_noise_sd": low_sd,
                "noise_sd": [math.sqrt(v) for v in nodes]}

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

    def _path(self, prior: np.ndarray, effects: np.ndarray,
              count: int = 2049) -> tuple[np.ndarray, np.ndarray] | None:
        """The path the candidate is sought on: x(t) = clip(p + t d, -1, 1), p the prior, d the
        searched factors' main effects (least squares on the initial runs, every factor coded),
        from the corner the effects predict lowest to the one they predict highest. Under the
        main-effects model its angle runs over the box's whole range, so it crosses the target
        where the box can reach it; on one line the runs pin the crossing down as a 1-D root
        instead of spreading over a (k-1)-dimensional contour. Returns the path's settings, in order
        along t (the low end first), and d scaled to a largest component of 1."""
        d = effects[self._search]
        if not np.all(np.isfinite(d)) or float(np.max(np.abs(d))) <= 1e-12:
            return None
        d = d / float(np.max(np.abs(d)))
        p = prior[self._search]
        moving = np.abs(d) > 1e-9
        ends = np.concatenate([(np.sign(d[moving]) - p[moving]) / d[moving], (-np.sign(d[moving]) - p[moving]) / d[moving]])
        t = np.linspace(float(np.min(ends)), float(np.max(ends)), count)
        points = np.round(np.clip(p[None, :] + t[:, None] * d[None, :], -1.0, 1.0), 9)
        moved = np.concatenate([[True], np.any(np.diff(points, axis=0) != 0.0, axis=1)])
        return self._embed(points[moved]), d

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
        """-log[P(|f(x) - target| < margin) (1 - prior_weight d^2)]: the placement probability, and a
        preference for the prior (d^2: mean squared coded distance, 1 from the centre to a corner)
        that picks one setting among the many on the target contour. The preference scales the
        probability (a corner gives up the fraction prior_weight of its own), so it can only choose
        between settings about as likely to be on target, never pull the search back to the centre
        where the target is not: with the target far from the prior every probability is small,
        and the log (exact in the tails) still ranks them (an additive preference, tried first,
        kept the search at a centre 6 deg off while the corner held the target)."""
        distance = np.sum((X[:, self._search] - prior[self._search]) ** 2, axis=1) / len(self._search)
        preference = np.maximum(1.0 - self.options.prior_weight * distance, 1e-12)
        return -(log_within(post, target, margin) + np.log(preference))

    def _candidate(self, model: Model, candidates: np.ndarray, target: float, margin: float,
                   prior: np.ndarray, refine: bool = True) -> dict[str, Any]:
        from scipy.optimize import minimize

        pool = np.vstack([candidates, self._observed(model)])
        loss = self._loss(model.posterior(pool), pool, target, margin, prior)
        best_x, best_loss = pool[int(np.argmin(loss))], float(np.min(loss))
        k = len(self._search)

        def objective(z: np.ndarray) -> float:
            x = self._embed(z[None, :])
            return float(self._loss(model.posterior(x), x, target, margin, prior)[0])

        for start in pool[np.argsort(loss, kind="stable")[:3 if refine else 0]]:
            result = minimize(objective, start[self._search], method="L-BFGS-B", bounds=[(-1.0, 1.0)] * k,
                              options={"maxiter": 60})
            if result.fun < best_loss - 1e-12:
                best_x, best_loss = self._embed(np.clip(result.x, -1.0, 1.0)[None, :])[0], float(result.fun)
        observed = self._observed(model)
        if self.options.keep_run_settings and len(observed):
            # a setting already run is as good as the prior: its runs pin it down, and walking the
            # candidate along the contour towards the prior would restart that each batch
            kept = -log_within(model.posterior(observed), target, margin)
            if float(np.min(kept)) <= best_loss:
                best_x, best_loss = observed[int(np.argmin(kept))], float(np.min(kept))
        best_x = np.round(best_x, 6)
        post = model.posterior(best_x[None, :])
        mean, sd = float(post.mean[0]), float(post.sd[0])
        probability = float(within(post, target, margin)[0])
        return {"x": best_x, "mean": mean, "sd": sd, "probability": probability, "loss": best_loss,
                "expected_squared_deviation": (mean - target) ** 2 + sd**2}

    def _plan_batch(self, model: Model, best: dict[str, Any], candidates: np.ndarray, target: float, margin: float,
                    q: int, first_point: int, planned: dict,
                    probe: np.ndarray | None = None) -> tuple[list[DesignPoint], list[dict]]:
        if probe is not None:  # a factor just joined the search: its setting towards the target, replicated
            post = model.posterior(probe[None, :])
            chosen = [probe] * q
            reasons = [{"kind": "probe", "mean": float(post.mean[0]), "sd": float(post.sd[0]), "reason": (
                "the factor that joined the search, at the level its screening effect says moves the angle towards "
                "the target, from the slice's setting nearest the target: runs there show whether it reaches "
                "(the model knows the factor only from the screening)")}] * q
            return self._design_points(chosen, first_point, planned), reasons
        chosen: list[np.ndarray] = [best["x"]]
        observed = {tuple(np.round(row, 6)) for row in model.X}
        reasons = [{"kind": "replicate" if tuple(best["x"]) in observed else "candidate", "mean": best["mean"],
                    "sd": best["sd"], "reason": (
                        f"the calibration candidate: the setting{self._where} most likely within the margin of {target:g} deg "
                        f"near the prior (predicted {best['mean']:.3f} +- {best['sd']:.3f} deg, P within +-{margin:g} = "
                        f"{best['probability']:.3f})" + (" -- a replicate of a point already run" if
                                                          tuple(best["x"]) in observed else ""))}]
        _, df = self._replicates(self._observed_rows(model), np.zeros(len(self._observed_rows(model))))
        if df < MIN_REPLICATE_DF and q >= 2:
            chosen.append(best["x"])
            reasons.append({"kind": "replicate", "mean": best["mean"], "sd": best["sd"], "reason": (
                f"a replicate of the candidate: the seed noise is measured by repeated settings ({df} degree(s) of "
                f"freedom so far, {MIN_REPLICATE_DF} wanted) before the model's sd is trusted")})
        if self.options.batch_fill == "replicates" and tuple(best["x"]) in observed:
            while len(chosen) < q:  # the candidate's own runs: its angle measured, no shape bias
                chosen.append(best["x"])
                reasons.append({"kind": "replicate", "mean": best["mean"], "sd": best["sd"], "reason": (
                    "a replicate of the candidate, a setting already run: its runs measure the set's angle "
                    "without the model's shape bias (strategy.batch_fill = 'replicates')")})
        if len(chosen) < q:  # places left for variance-reducing points: where they should teach the model
            near, weights = self._contour_weights(model, best, candidates, target, margin)
        while len(chosen) < q:
            fantasy = model.conditioned(np.array(chosen))
            pool = np.vstack([candidates, np.array(chosen), self._observed(model)])
            gain = fantasy.variance_reduction(near, pool, weights)
            z = np.round(pool[int(np.argmax(gain))], 6)
            post = model.posterior(z[None, :])
            replicate = tuple(z) in observed or any(np.allclose(z, c) for c in chosen)
            reasons.append({"kind": "replicate" if replicate else "variance", "mean": float(post.mean[0]),
                            "sd": float(post.sd[0]), "reason": (
                                "the run that most lowers the posterior variance at the candidate, the batch's "
                                "earlier points counted as pending" + (" -- a replicate: the seed noise dominates "
                                                                      "there" if replicate else ""))})
            chosen.append(z)
        return self._design_points(chosen, first_point, planned), reasons

    def _design_points(self, chosen: list[np.ndarray], first_point: int, planned: dict) -> list[DesignPoint]:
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
        return points

    def _contour_weights(self, model: Model, best: dict[str, Any], candidates: np.ndarray, target: float,
                         margin: float, count: int = 32) -> tuple[np.ndarray, np.ndarray]:
        """Where the batch's other runs should teach the model: the candidate (half the weight) and
        the `count` settings next most likely on the target contour near the prior (the rest, in
        proportion to P(|f - target| < m) (1 - prior_weight d^2)). Learning only the candidate's
        own value (its replicates) pins down a setting whose mean may drift off target, with
        nothing learned about where else the contour runs (measured on the tuning set: a corner
        run 20 times, 0.4-0.7 deg off, while the contour crossed the box beside it)."""
        loss = self._loss(model.posterior(candidates), candidates, target, margin, self._prior)
        order = np.argsort(loss, kind="stable")[:count]
        score = np.exp(-(loss[order] - float(np.min(loss[order]))))
        near = np.vstack([best["x"][None, :], candidates[order]])
        weights = np.concatenate([[0.5], 0.5 * score / float(np.sum(score))])
        return near, weights

    def _recruit(self, model: Model, sought: np.ndarray, candidates: np.ndarray,
                 effects: tuple[np.ndarray, np.ndarray], target: float) -> tuple[str, np.ndarray, np.ndarray, str] | None:
        """A held factor to add to the search when the searched slice cannot reach the target: every
        setting of it (the path's and the box's) is predicted on one side of the target, the
        nearest one sought beyond it with P >= RECRUIT_BEYOND, and a factor the screening left at
        its middle has a main effect that moves the angle towards the target (t >= RECRUIT_T: the
        least-squares coefficient on the initial runs over its standard error sigma
        sqrt[(D'D)^-1]_jj at the measured seed sd sigma). A 12-run screening at a seed sd of
        the effects' size misses factors the target needs (benchmark corner_only, sd 5: X2 or X3
        missed in most failed studies). Returns (factor, probe, start, reason): the probe is the
        nearest setting with the factor at that level, start the nearest setting itself."""
        held = [j for j, n in enumerate(self.names) if n not in self.active]
        coef, unscaled = effects
        if not held or not np.all(np.isfinite(coef)):
            return None
        whole = model.posterior(candidates).mean - target
        post = model.posterior(sought)
        gap = post.mean - target
        if np.any(np.concatenate([gap, whole]) > 0) and np.any(np.concatenate([gap, whole]) < 0):
            return None  # the slice's predictions bracket the target: it crosses somewhere
        i = int(np.argmin(np.abs(gap)))
        off, sd = float(gap[i]), max(float(post.sd[i]), 1e-12)
        beyond = float(stats.norm.cdf(abs(off) / sd))
        if beyond < RECRUIT_BEYOND:
            return None
        se = np.sqrt(model.noise_var * unscaled)  # sigma^2 (D'D)^-1
        t = {j: abs(float(coef[j])) / max(float(se[j]), 1e-12) for j in held}
        j = max(held, key=lambda k: (t[k], -k))
        if t[j] < RECRUIT_T:
            return None
        level = -math.copysign(1.0, off) * math.copysign(1.0, float(coef[j]))  # towards the target
        start = sought[i].copy()
        probe = start.copy()
        probe[j] = level
        name = self.names[j]
        reason = (f"after {self._used} runs the searched slice's setting nearest the target is predicted "
                  f"{post.mean[i]:.3f} +- {sd:.3f} deg, beyond {target:g} deg with P = {beyond:.3f}: the slice cannot "
                  f"reach it. {name}, held at its middle since the screening, has a main effect of "
                  f"{2.0 * float(coef[j]):+.3g} deg low to high (t = {t[j]:.2f} at the measured seed sd "
                  f"{math.sqrt(model.noise_var):.3g} deg) that moves the angle towards the target, so it is "
                  f"searched from now on, first at its {'high' if level > 0 else 'low'} level from that setting")
        return name, probe, start, reason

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

    def _budget_message(self, best: dict[str, Any], outlook: dict[str, Any], margin: float,
                        verification_margin: float) -> str:
        """Why the search stopped on budget, and the budget the measured noise calls for: the runs'
        worth of information the placement needs at the candidate, n = (z tau / gap)^2 with gap the
        room left between the candidate's mean and the margin (the whole margin if it proves on
        target), plus a TOST's runs at the same noise for a set off by half the placement margin."""
        from demcal.doe import equivalence_runs_needed

        opt = self.options
        noise_sd = float(np.median(outlook["noise_sd"]))
        z = stats.norm.ppf(0.5 + opt.probability / 2)
        off = abs(best["mean"] - self.core.target)
        gap = margin - off
        now = noise_sd**2 / max(best["sd"] ** 2, 1e-12)  # runs' worth of information at the candidate
        head = (f"the budget strategy.max_runs = {opt.max_runs} is spent ({self._used} runs, {outlook['runs']} left "
                f"for verification, at least {outlook['floor']} needed) at P = {outlook['now']:.3f} < "
                f"{opt.probability} that the set is within +-{margin:g} deg and the verification passes")
        if gap <= 0:
            head += (f"; the best setting is predicted {best['mean']:.2f} deg, {off:.2f} deg from the target (more than "
                     f"the +-{margin:g} deg placement margin): more runs may move it, or the ranges miss the target")
            gap = margin
        need = max(0.0, (z * noise_sd / gap) ** 2 - now)
        verify = equivalence_runs_needed(noise_sd, verification_margin, bias=margin / 2,
                                         alpha=self._nominal_alpha(max(outlook["runs"], 30)))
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
