"""Verification of calibrated parameters: relative error (Eq. 5), t-tests and equivalence.

- Eq. 5 of the seed paper: Y = |theta' - theta| / theta x 100 %.
- one-sample t-test of the verification runs against the physical value
  (t = (mean - target) / (s / sqrt(n)), df = n - 1, two-sided p) -- the paper's test: it asks
  "is a difference detectable?";
- Welch's unequal-variance t-test against physical replicates, when given;
- the equivalence test (TOST, two one-sided t-tests, Schuirmann 1987) against target +- margin:
  it asks "is the mean within the margin, with confidence?" (statsmodels' ttost_mean).

Identical values (sd 0) leave a t statistic without a spread: both tests then carry a warning
(`VerificationWarning`, and `.warning` on the result) instead of a silent t = -inf, p = 0.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from decimal import Decimal

import numpy as np
from scipy import stats

from demcal.errors import DemcalError


class VerificationWarning(UserWarning):
    """A verification whose statistics are legal but not meaningful (e.g. identical values)."""


def identical_values_warning(values: np.ndarray) -> str | None:
    """The message for verification values without spread (sd 0), or None."""
    if values.size >= 2 and float(np.ptp(values)) == 0.0:
        return (f"all {values.size} verification values are identical ({values[0]:g}): with sd 0 a t statistic "
                "is +-inf or undefined and its p says nothing; a seeded simulation does not repeat to the digit, "
                "so check that the runner uses its seed (or that the response is not quantised)")
    return None


def relative_error_percent(simulated, physical) -> np.ndarray | float:
    """Eq. 5 of the seed paper: |simulated - physical| / physical x 100."""
    simulated = np.asarray(simulated, dtype=float)
    physical = float(physical)
    if physical == 0:
        raise DemcalError("the physical value must be non-zero for a relative error", field="target")
    # Eq. 5 of the seed paper
    out = np.abs(simulated - physical) / abs(physical) * 100.0
    return float(out) if out.ndim == 0 else out


def decimals_of(values) -> int:
    """The number of decimals the values are written with (at most 6)."""
    best = 0
    for v in np.asarray(values, dtype=float).ravel():
        exp = Decimal(repr(round(float(v), 6))).normalize().as_tuple().exponent
        best = max(best, -int(exp) if isinstance(exp, int) and exp < 0 else 0)
    return min(best, 6)


@dataclass(frozen=True)
class VerificationResult:
    values: np.ndarray
    target: float
    n: int
    mean: float
    sd: float
    relative_error_percent: float
    reported_mean: float
    reported_relative_error_percent: float
    t: float
    df: int
    p: float
    mean_ci: tuple[float, float]
    alpha: float
    physical_replicates: np.ndarray | None = None
    welch_t: float | None = None
    welch_df: float | None = None
    welch_p: float | None = None
    warning: str | None = None

    @property
    def significant(self) -> bool:
        """True when the simulated mean differs from the target at level alpha."""
        return self.p < self.alpha

    def to_dict(self) -> dict:
        out = {"n": self.n, "mean": self.mean, "sd": self.sd, "target": self.target,
               "relative_error_percent": self.relative_error_percent,
               "reported_mean": self.reported_mean,
               "reported_relative_error_percent": self.reported_relative_error_percent,
               "t": self.t, "df": self.df, "p": self.p, "mean_ci": list(self.mean_ci),
               "alpha": self.alpha, "significant": self.significant, "warning": self.warning}
        if self.physical_replicates is not None:
            out.update({"physical_n": int(self.physical_replicates.size),
                        "physical_mean": float(self.physical_replicates.mean()),
                        "physical_sd": float(self.physical_replicates.std(ddof=1)),
                        "welch_t": self.welch_t, "welch_df": self.welch_df, "welch_p": self.welch_p})
        return out

    def summary(self) -> str:
        verdict = "differs significantly" if self.significant else "does not differ significantly"
        lines = [f"n = {self.n}, mean = {self.mean:.4f} (reported {self.reported_mean:g}), sd = {self.sd:.4f}",
                 f"relative error (Eq. 5) = {self.relative_error_percent:.2f}% "
                 f"(from the reported mean: {self.reported_relative_error_percent:.2f}%)",
                 f"one-sample t-test vs {self.target:g}: t = {self.t:.4f}, df = {self.df}, p = {self.p:.4f}"]
        if self.welch_p is not None:
            lines.append(f"Welch t-test vs {self.physical_replicates.size} physical replicates: "
                         f"t = {self.welch_t:.4f}, df = {self.welch_df:.2f}, p = {self.welch_p:.4f}")
        lines.append(f"At alpha = {self.alpha:g} the simulated mean {verdict} from the physical value.")
        if self.warning:
            lines.append(f"Warning: {self.warning}")
        return "\n".join(lines)


def verify_against_target(values, target: float | None = None, physical_replicates=None,
                          alpha: float = 0.05) -> VerificationResult:
    """Compare verification runs with the physical value.

    ``target`` defaults to the mean of ``physical_replicates``. ``reported_mean`` is the mean
    rounded to the decimals the values carry, as a paper prints it;
    ``reported_relative_error_percent`` is Eq. 5 from that rounded mean (the paper's 0.28 %
    comes from the printed mean 32.53; the unrounded mean 32.534 gives 0.26 %).
    """
    v = np.asarray(values, dtype=float).ravel()
    if v.size < 2 or not np.all(np.isfinite(v)):
        raise DemcalError(f"needs at least 2 finite verification values, got {v.size}", field="values")
    phys = None
    if physical_replicates is not None:
        phys = np.asarray(physical_replicates, dtype=float).ravel()
        if phys.size < 2 or not np.all(np.isfinite(phys)):
            raise DemcalError(f"needs at least 2 finite physical values, got {phys.size}",
                              field="physical_replicates")
        if target is None:
            target = float(phys.mean())
    if target is None:
        raise DemcalError("give the physical target value or physical replicates", field="target")
    target = float(target)
    n = int(v.size)
    mean = float(v.mean())
    sd = float(v.std(ddof=1))
    warning = identical_values_warning(v)
    if warning:
        warnings.warn(warning, VerificationWarning, stacklevel=2)
    # one-sample t statistic against the physical value
    if sd > 0:
        t = (mean - target) / (sd / np.sqrt(n))
        p = float(2 * stats.t.sf(abs(t), n - 1))
    else:  # no spread: the limit of the statistic, flagged by `warning`
        t = float("inf") * np.sign(mean - target) if mean != target else float("nan")
        p = 0.0 if mean != target else 1.0
    half = stats.t.ppf(1 - alpha / 2, n - 1) * sd / np.sqrt(n)
    dec = decimals_of(v)
    reported = round(mean, dec)
    welch = (None, None, None)
    if phys is not None:
        # Welch t-test with Welch-Satterthwaite degrees of freedom
        va, vb = sd**2 / n, phys.var(ddof=1) / phys.size
        wt = (mean - phys.mean()) / np.sqrt(va + vb)
        wdf = (va + vb) ** 2 / (va**2 / (n - 1) + vb**2 / (phys.size - 1))
        welch = (float(wt), float(wdf), float(2 * stats.t.sf(abs(wt), wdf)))
    return VerificationResult(values=v, target=target, n=n, mean=mean, sd=sd,
                              relative_error_percent=relative_error_percent(mean, target),
                              reported_mean=reported,
                              reported_relative_error_percent=relative_error_percent(reported, target),
                              t=float(t), df=n - 1, p=p, mean_ci=(mean - half, mean + half), alpha=alpha,
                              physical_replicates=phys, welch_t=welch[0], welch_df=welch[1],
                              welch_p=welch[2], warning=warning)


@dataclass(frozen=True)
class EquivalenceResult:
    """Two one-sided t-tests (TOST) of the mean against target - margin and target + margin."""

    values: np.ndarray
    target: float
    margin: float
    alpha: float
    n: int
    mean: float
    sd: float
    df: int
    t_lower: float  # H0: mean <= target - margin
    p_lower: float
    t_upper: float  # H0: mean >= target + margin
    p_upper: float
    p: float  # the TOST p: the larger of the two one-sided p
    ci_tost: tuple[float, float]  # the (1 - 2 alpha) CI: inside +-margin <=> p < alpha
    ci95: tuple[float, float]  # the 95 % CI of the mean (reported)
    warning: str | None = None

    @property
    def equivalent(self) -> bool:
        """The mean lies within target +- margin with confidence 1 - alpha."""
        return self.p < self.alpha

    @property
    def non_equivalent(self) -> bool:
        """The (1 - 2 alpha) CI lies wholly outside target +- margin: more runs cannot help."""
        low, high = self.ci_tost
        return low > self.target + self.margin or high < self.target - self.margin

    @property
    def decision(self) -> str:
        return "equivalent" if self.equivalent else "not equivalent" if self.non_equivalent else "undecided"

    def to_dict(self) -> dict:
        return {"n": self.n, "mean": self.mean, "sd": self.sd, "target": self.target, "margin": self.margin,
                "alpha": self.alpha, "df": self.df, "t_lower": self.t_lower, "p_lower": self.p_lower,
                "t_upper": self.t_upper, "p_upper": self.p_upper, "p": self.p, "ci_tost": list(self.ci_tost),
                "ci95": list(self.ci95), "equivalent": self.equivalent, "decision": self.decision,
                "warning": self.warning}

    def summary(self) -> str:
        level = 100 * (1 - 2 * self.alpha)
        lines = [f"n = {self.n}, mean = {self.mean:.4f}, sd = {self.sd:.4f}, 95 % CI {self.ci95[0]:.4f}..{self.ci95[1]:.4f}",
                 f"TOST vs {self.target:g} +- {self.margin:g}: t = {self.t_lower:.4f} (lower), {self.t_upper:.4f} "
                 f"(upper), df = {self.df}, p = {self.p:.4g}; {level:g} % CI {self.ci_tost[0]:.4f}..{self.ci_tost[1]:.4f}",
                 f"At alpha = {self.alpha:g}: {self.decision}."]
        if self.warning:
            lines.append(f"Warning: {self.warning}")
        return "\n".join(lines)


def equivalence_test(values, target: float, margin: float, alpha: float = 0.05) -> EquivalenceResult:
    """TOST of the verification runs: is |mean - target| < margin, with confidence 1 - alpha?

    t_lower = (mean - (target - margin)) / (s / sqrt(n)), p_lower = P(T_{n-1} > t_lower);
    t_upper = (mean - (target + margin)) / (s / sqrt(n)), p_upper = P(T_{n-1} < t_upper);
    p = max(p_lower, p_upper). Equivalent (p < alpha) exactly when the (1 - 2 alpha) CI of the
    mean lies inside target +- margin. Computed by statsmodels' `DescrStatsW.ttost_mean`.
    """
    from statsmodels.stats.weightstats import DescrStatsW

    v = np.asarray(values, dtype=float).ravel()
    if v.size < 2 or not np.all(np.isfinite(v)):
        raise DemcalError(f"needs at least 2 finite verification values, got {v.size}", field="values")
    if not (np.isfinite(margin) and margin > 0):
        raise DemcalError(f"margin is {margin}; give a positive number of degrees", field="verification.margin_deg")
    if not 0 < alpha < 0.5:
        raise DemcalError(f"alpha is {alpha}; an equivalence test takes 0 < alpha < 0.5", field="verification.alpha")
    target, margin = float(target), float(margin)
    n, mean, sd = int(v.size), float(v.mean()), float(v.std(ddof=1))
    low, high = target - margin, target + margin
    warning = identical_values_warning(v)
    if sd > 0:
        p, (t_lower, p_lower, _), (t_upper, p_upper, _) = DescrStatsW(v).ttost_mean(low, high)
        half = float(stats.t.ppf(1 - alpha, n - 1)) * sd / np.sqrt(n)
        half95 = float(stats.t.ppf(0.975, n - 1)) * sd / np.sqrt(n)
    else:  # no spread: the limits of the statistics, flagged by `warning`
        warnings.warn(warning, VerificationWarning, stacklevel=2)
        t_lower = float("inf") if mean > low else float("-inf") if mean < low else float("nan")
        t_upper = float("inf") if mean > high else float("-inf") if mean < high else float("nan")
        p_lower = 0.0 if mean > low else 1.0
        p_upper = 0.0 if mean < high else 1.0
        p, half, half95 = max(p_lower, p_upper), 0.0, 0.0
    return EquivalenceResult(values=v, target=target, margin=margin, alpha=alpha, n=n, mean=mean, sd=sd, df=n - 1,
                             t_lower=float(t_lower), p_lower=float(p_lower), t_upper=float(t_upper),
                             p_upper=float(p_upper), p=float(p), ci_tost=(mean - half, mean + half),
                             ci95=(mean - half95, mean + half95), warning=warning)


NEVER_ENOUGH_RUNS = 10**9  # what `equivalence_runs_needed` returns when the mean lies outside the margin


def equivalence_runs_needed(sd: float, margin: float, bias: float = 0.0, alpha: float = 0.05,
                            power: float = 0.8) -> int:
    """Runs a TOST needs to pass with probability `power` at a true difference `bias` (normal
    approximation, Chow et al. 2008 eq. 3.2.4 for bias 0 / 3.2.5 otherwise):
    n = ((z_{1-alpha} + z_{1-beta/2})^2 if bias = 0 else (z_{1-alpha} + z_{1-beta})^2) sd^2 / (margin - |bias|)^2."""
    gap = margin - abs(bias)
    if gap <= 0:
        return NEVER_ENOUGH_RUNS  # never: the mean is outside the margin
    z_beta = stats.norm.ppf(1 - (1 - power) / 2) if bias == 0 else stats.norm.ppf(power)
    return max(2, int(np.ceil(((stats.norm.ppf(1 - alpha) + z_beta) * sd / gap) ** 2)))
