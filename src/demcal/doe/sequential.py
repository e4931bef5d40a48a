"""A group-sequential equivalence test: the TOST looked at more than once, its error spent.

Looking at a TOST after 5 runs, then 10, then 20 ... and stopping at the first pass inflates
its false-pass rate: each look is another chance for a set on the margin edge to pass
(measured: 10.6 % at sd 2, +-2 deg, four looks, against 4.2 % for one). The cure is the one
clinical two-stage designs use (Pocock 1977; for equivalence, the bioequivalence two-stage
"method B" of Potvin et al. 2008, 94.12 % CIs at both stages): every look tests at the same
smaller nominal level alpha', chosen so that under the null the chance that ANY look passes is
alpha. With z-statistics whose correlation between looks i < j is sqrt(n_i / n_j) (cumulative
data), alpha' = 1 - Phi(c) where P(max_k Z_k > c) = alpha (one-sided; each of the TOST's two
tests is one-sided), computed by scipy's multivariate normal integral. The planned looks
double the runs (first, 2 first, 4 first, ...) and the last is at `most`; the looks actually
taken may come earlier (a look that decides stops), which only lowers the error spent.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import optimize, stats

from demcal.errors import DemcalError


def look_correlation(sizes) -> np.ndarray:
    """corr(Z_i, Z_j) = sqrt(n_i / n_j) for i <= j: the z-statistics of cumulative data."""
    n = np.asarray(sizes, dtype=float)
    small, large = np.minimum.outer(n, n), np.maximum.outer(n, n)
    return np.sqrt(small / large)


def pocock_constant(sizes, alpha: float, sides: int = 1) -> float:
    """The common critical value c of a test looked at after each of `sizes` observations:
    P(max_k Z_k > c) = alpha (sides = 1) or P(max_k |Z_k| > c) = alpha (sides = 2), under the null."""
    return _pocock_constant(tuple(int(s) for s in sizes), float(alpha), int(sides))


@lru_cache(maxsize=256)
def _pocock_constant(sizes: tuple[int, ...], alpha: float, sides: int) -> float:
    sizes = list(sizes)
    if not sizes or any(s < 1 for s in sizes) or sorted(set(sizes)) != sizes:
        raise DemcalError(f"look sizes {sizes} must be increasing positive run counts", field="verification.looks")
    if not 0 < alpha < 0.5:
        raise DemcalError(f"alpha is {alpha}; take 0 < alpha < 0.5", field="verification.alpha")
    if len(sizes) == 1:
        return float(stats.norm.ppf(1 - alpha / sides))
    corr = look_correlation(sizes)
    k = len(sizes)

    def crossing(c: float) -> float:  # P(some look crosses c) - alpha
        # scipy's integration (Genz) is randomised: a fixed seed per call keeps c deterministic
        mvn = stats.multivariate_normal(mean=np.zeros(k), cov=corr, allow_singular=True, seed=0,
                                        abseps=2e-5, releps=1e-4)
        upper = np.full(k, c)
        inside = mvn.cdf(upper) if sides == 1 else mvn.cdf(upper, lower_limit=-upper)
        return 1.0 - float(inside) - alpha

    low = float(stats.norm.ppf(1 - alpha / sides))  # one look
    high = float(stats.norm.ppf(1 - alpha / (sides * len(sizes))))  # Bonferroni over the looks
    return float(optimize.brentq(crossing, low - 1e-9, high + 1e-6, xtol=1e-5))


def planned_looks(first: int, most: int, looks: int) -> list[int]:
    """The planned run counts: first, 2 first, 4 first, ... (at most `looks` - 1 of them, below
    `most`), then `most`; one look: `first` alone (the fixed-size TOST)."""
    if looks <= 1 or most <= first:
        return [first]
    sizes = [first * 2**k for k in range(looks - 1) if first * 2**k < most]
    return sizes + [most]


@dataclass(frozen=True)
class SequentialPlan:
    """A sequential TOST: `looks` looks at most, the first at `first` runs, the last at `most`;
    every look at the nominal level `nominal_alpha`, which spends `alpha` over the planned looks."""

    first: int
    most: int
    looks: int
    alpha: float
    sizes: tuple[int, ...]
    nominal_alpha: float

    @classmethod
    def make(cls, first: int, most: int, looks: int, alpha: float) -> "SequentialPlan":
        first, most = int(first), int(max(first, most))
        sizes = tuple(planned_looks(first, most, looks))
        nominal = float(alpha) if len(sizes) == 1 else float(stats.norm.sf(pocock_constant(sizes, alpha)))
        return cls(first, most, len(sizes), float(alpha), sizes, nominal)

    def next_size(self, look: int, n: int, mean_offset: float, sd: float, margin: float, batch: int = 1) -> int:
        """Runs at the next look after look `look` (1-based) at n runs whose mean is `mean_offset`
        from the target with sd `sd`: what the TOST needs at 80 % power at the observed sd and
        offset (`equivalence_runs_needed`, at the nominal level), at least one batch more; before
        the last planned look at most twice the runs so far (the offset of a few runs is itself
        noisy: at 5 runs its se is sd / 2.2, and the need grows as 1 / (margin - |offset|)^2);
        never above `most`."""
        from demcal.doe.verify import equivalence_runs_needed

        needed = equivalence_runs_needed(sd, margin, bias=mean_offset, alpha=self.nominal_alpha)
        last = look + 1 >= self.looks
        step = max(batch, needed - n) if last else max(batch, min(needed - n, n))
        step = int(math.ceil(step / batch) * batch)
        return int(min(self.most, n + step))


def sequential_pass_rate(bias: float, sd: float, margin: float, plan: SequentialPlan, draws: int = 20000,
                         batch: int = 1, seed: int = 0) -> tuple[float, float]:
    """Monte Carlo of the sequential TOST at a true offset `bias`: (P(pass), mean runs taken),
    normal runs of sd `sd`, the looks chosen by `plan.next_size` as `run_verification` does."""
    rng = np.random.default_rng(seed)
    x = rng.normal(bias, sd, (draws, plan.most))
    csum, csq = np.cumsum(x, axis=1), np.cumsum(x**2, axis=1)
    n = np.full(draws, plan.first)
    open_ = np.ones(draws, dtype=bool)
    passed = np.zeros(draws, dtype=bool)
    t = {k: float(stats.t.ppf(1 - plan.nominal_alpha, k - 1)) for k in range(2, plan.most + 1)}
    for look in range(1, plan.looks + 1):
        idx = np.nonzero(open_)[0]
        if idx.size == 0:
            break
        k = n[idx]
        mean = csum[idx, k - 1] / k
        var = np.maximum((csq[idx, k - 1] - k * mean**2) / (k - 1), 0.0)
        half = np.array([t[int(v)] for v in k]) * np.sqrt(var / k)
        ok = (mean - half > -margin) & (mean + half < margin)
        out = (mean + half < -margin) | (mean - half > margin)
        passed[idx[ok]] = True
        done = ok | out | (k >= plan.most) | (look >= plan.looks)
        open_[idx[done]] = False
        for j in np.nonzero(~done)[0]:
            i = idx[j]
            n[i] = plan.next_size(look, int(k[j]), float(mean[j]), float(math.sqrt(var[j])), margin, batch)
    return float(np.mean(passed)), float(np.mean(n))
