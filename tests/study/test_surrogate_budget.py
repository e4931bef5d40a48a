"""The surrogate's split of the budget between search and verification: the TOST pass and success
probabilities against Monte-Carlo studies of the TOST itself (sample sd, t quantile, hand-computed),
the residual degrees of freedom of the white noise, and the stop rule's outlook (more search where
it helps, a "balanced" stop where the seed sd makes more search useless)."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest
from scipy import stats

from demcal.study.strategies.surrogate import (Options, Posterior, Strategy, success_probability,
                                               tost_pass_probability)

ALPHA = 0.05


def monte_carlo_tost(bias: np.ndarray, runs: int, noise_sd: float, margin: float, rng) -> np.ndarray:
    """Whether a TOST of `runs` N(bias, sd^2) draws passes, one study per bias, computed by hand:
    the (1 - 2 alpha) CI mean +- t_{1-alpha, n-1} s / sqrt(n) inside +-margin (Schuirmann 1987)."""
    draws = rng.normal(bias[:, None], noise_sd, size=(len(bias), runs))
    mean, s = draws.mean(axis=1), draws.std(axis=1, ddof=1)
    half = stats.t.ppf(1 - ALPHA, runs - 1) * s / math.sqrt(runs)
    return (mean - half > -margin) & (mean + half < margin)


@pytest.mark.parametrize("bias, runs, noise_sd, margin", [(0.0, 12, 2.0, 2.0), (0.8, 20, 2.0, 2.0),
                                                          (1.5, 30, 2.0, 2.0), (0.1, 6, 0.25, 0.5),
                                                          (0.0, 40, 5.0, 2.0)])
def test_tost_pass_probability_matches_simulated_tosts(bias, runs, noise_sd, margin):
    rng = np.random.default_rng(7)
    passed = monte_carlo_tost(np.full(40000, bias), runs, noise_sd, margin, rng)
    simulated = float(np.mean(passed))
    predicted = float(tost_pass_probability(np.array([bias]), runs, noise_sd, margin, ALPHA)[0])
    # the normal approximation (sd taken as known) against the real test: within 0.035 (+ 4 MC se)
    tolerance = 0.035 + 4 * math.sqrt(max(simulated * (1 - simulated), 1e-4) / len(passed))
    assert abs(predicted - simulated) < tolerance, (predicted, simulated)


@pytest.mark.parametrize("offset, sd, noise_sd, runs, placement, margin", [
    (0.0, 0.5, 2.0, 12, 1.0, 2.0),    # on target, a typical sd-2 calibration
    (0.6, 0.4, 2.0, 20, 1.0, 2.0),    # off by more than the candidate's sd
    (0.0, 1.5, 2.0, 10, 1.0, 2.0),    # unsure placement: the indicator cuts the band
    (0.05, 0.1, 0.25, 5, 0.25, 0.5),  # the quiet model
    (0.3, 0.8, 5.0, 40, 1.0, 2.0),    # noisy: the verification is the limit
    (0.0, 1e-4, 2.0, 12, 1.0, 2.0),   # a tiny sd: P_pass(offset) itself
])
def test_success_probability_matches_a_monte_carlo_study(offset, sd, noise_sd, runs, placement, margin):
    """P(|f - T| < placement and a TOST of `runs` fresh runs passes), f - T ~ N(offset, sd^2):
    drawn as studies -- a true angle, then `runs` seeded runs and the TOST by hand."""
    rng = np.random.default_rng(11)
    truth = rng.normal(offset, sd, size=60000)
    success = (np.abs(truth) < placement) & monte_carlo_tost(truth, runs, noise_sd, margin, rng)
    simulated = float(np.mean(success))
    predicted = success_probability(offset, sd, noise_sd, runs, placement, margin, ALPHA)
    tolerance = 0.035 + 4 * math.sqrt(max(simulated * (1 - simulated), 1e-4) / len(success))
    assert abs(predicted - simulated) < tolerance, (predicted, simulated)
    assert 0.0 <= predicted <= 1.0


def test_success_probability_limits():
    # far off target: no chance; a verification of one run cannot pass
    assert success_probability(10.0, 0.3, 2.0, 30, 1.0, 2.0, ALPHA) == pytest.approx(0.0, abs=1e-12)
    assert success_probability(0.0, 0.3, 2.0, 1, 1.0, 2.0, ALPHA) == 0.0
    # noise so large the TOST's half-width exceeds the margin: zero
    assert success_probability(0.0, 0.3, 20.0, 10, 1.0, 2.0, ALPHA) == 0.0
    # more verification runs never lower the chance; a surer placement never lowers it on target
    by_runs = [success_probability(0.2, 0.5, 2.0, n, 1.0, 2.0, ALPHA) for n in (5, 10, 20, 40, 80)]
    assert by_runs == sorted(by_runs) and by_runs[-1] > 0.9
    by_sd = [success_probability(0.0, s, 2.0, 30, 1.0, 2.0, ALPHA) for s in (1.5, 1.0, 0.5, 0.25)]
    assert by_sd == sorted(by_sd)


def test_residual_degrees_of_freedom_of_the_white_noise():
    """n - tr(H): about n - p for a GP that is a p-parameter linear fit in disguise, and a noise
    variance whose posterior quantiles bracket the planted sd."""
    from demcal.study.strategies.surrogate import Model

    rng = np.random.default_rng(3)
    X = rng.uniform(-1, 1, size=(40, 2))
    y = 30.0 + 3.0 * X[:, 0] - 2.0 * X[:, 1] + rng.normal(0.0, 1.0, size=40)
    model = Model(X, y, Options(length_scale_bounds=(0.3, 100.0)))
    # a smooth, nearly planar fit uses a few effective parameters (3 for a plane)
    assert 30.0 < model.residual_df < 38.0
    assert 0.6 < math.sqrt(model.noise_var) < 1.4


class _FixedModel:
    """A stand-in GP: a fixed posterior at the candidate, whatever the noise."""

    def __init__(self, mean: float, sd: float, noise_var: float, residual_df: float = 60.0):
        self.mean, self.sd, self.noise_var, self.residual_df = mean, sd, noise_var, residual_df
        self.y = np.zeros(int(residual_df))  # n = df: no correction of the white noise

    def with_noise(self, noise_var: float) -> "_FixedModel":
        return self

    def posterior(self, x) -> Posterior:
        return Posterior(np.array([self.mean]), np.array([self.sd]))


def _strategy(max_runs: int = 60, verification_max_runs=None, **options) -> Strategy:
    verification = SimpleNamespace(alpha=ALPHA, runs=5, max_runs=verification_max_runs, looks=4)
    cfg = SimpleNamespace(verification=verification, verification_test="equivalence")
    # the stand-in model has no likelihood to profile: its seed variance's posterior is the chi2 of
    # its residual degrees of freedom (noise_posterior = "corrected", with n = df no correction)
    options.setdefault("noise_posterior", "corrected")
    strategy = Strategy(SimpleNamespace(cfg=cfg), Options(max_runs=max_runs, batch=2, **options))
    return strategy


def _outlook(mean: float, sd: float, noise_sd: float, left: int, margin: float = 2.0, used: int = 20, **options):
    strategy = _strategy(**options)
    strategy._used = used
    model = _FixedModel(mean, sd, noise_sd**2)
    empty = np.zeros((0, 1))
    return strategy._outlook(model, {"x": np.zeros(1)}, empty, np.zeros(0), left, 2, 32.62, margin / 2, margin)


def test_the_outlook_searches_on_where_search_pays():
    # seed sd 2, the candidate's sd 0.8 against a placement margin of 1: more search raises the
    # chance of ending placed and verified, and the runs left allow it
    outlook = _outlook(32.8, 0.8, 2.0, left=40)
    assert outlook["more"] > 0 and outlook["later"] > outlook["now"] + 0.05
    # a TOST on target, 80 % power, each of 4 looks at Pocock's nominal 0.0178 (planned 5, 10, 20,
    # 30 runs), at the lowest plausible seed sd: 2 deg's 10 % quantile with 60 degrees of freedom,
    # s^2 60 / chi2_{0.9, 60} = 4 x 0.806; Chow's n = (z_0.9822 + z_0.9)^2 sd^2 / M^2 = 11.4 x 0.806 = 9.2
    assert outlook["floor"] == _chow_floor(2.0, 60.0, 2.0)


def test_the_balanced_stop_where_the_seed_sd_makes_search_useless():
    # seed sd 5 against +-2 deg: each search run costs the verification more than it gains
    outlook = _outlook(32.7, 0.5, 5.0, left=70)
    assert outlook["more"] == 0 and outlook["now"] >= outlook["later"]
    # the same placement at seed sd 2 has room to spare: verification almost sure either way
    quiet = _outlook(32.7, 0.5, 2.0, left=70)
    assert quiet["now"] > outlook["now"]


def test_the_search_never_eats_the_verification_floor():
    # 12 runs left at seed sd 2: the floor (9) leaves one batch of search at most
    outlook = _outlook(32.8, 0.8, 2.0, left=12)
    assert outlook["more"] <= 12 - outlook["floor"]
    assert outlook["runs"] == 12


class _SliceModel:
    """A stand-in GP over one searched factor: the mean is given by a function of x, sd fixed;
    X holds the settings already run."""

    def __init__(self, mean, sd: float, X):
        self.mean, self.sd, self.X = mean, sd, np.atleast_2d(np.asarray(X, dtype=float))

    def posterior(self, Z) -> Posterior:
        Z = np.atleast_2d(Z)
        return Posterior(np.array([self.mean(z[0]) for z in Z]), np.full(len(Z), self.sd))


def _one_factor(keep: bool) -> Strategy:
    strategy = Strategy(SimpleNamespace(cfg=None), Options(max_runs=60, batch=2, keep_run_settings=keep))
    strategy.names, strategy._search = ["a"], np.array([0])
    return strategy


def test_a_setting_already_run_stays_the_candidate():
    target, margin = 32.62, 0.5
    candidates = np.linspace(-1, 1, 41)[:, None]
    prior = np.zeros(1)
    flat = _SliceModel(lambda x: target, 0.2, [[0.6]])  # every setting on target, one run at 0.6
    kept = _one_factor(True)._candidate(flat, candidates, target, margin, prior)
    assert kept["x"][0] == pytest.approx(0.6)  # as likely on target as the prior's centre: stays
    walked = _one_factor(False)._candidate(flat, candidates, target, margin, prior)
    assert abs(walked["x"][0]) < 0.05  # without it the preference takes the centre
    # a setting run but off target does not hold the candidate
    off = _SliceModel(lambda x: target + (1.5 if abs(x - 0.6) < 1e-9 else 0.0), 0.2, [[0.6]])
    moved = _one_factor(True)._candidate(off, candidates, target, margin, prior)
    assert abs(moved["x"][0] - 0.6) > 0.05


def _chow_floor(sd: float, df: float, margin: float, nominal: float = 0.017763) -> int:
    """Chow's TOST runs on target (80 % power) at the seed sd's 10 % posterior quantile, computed here."""
    from scipy import stats

    low = sd**2 * df / stats.chi2.ppf(0.9, df)
    return max(5, math.ceil((stats.norm.ppf(1 - nominal) + stats.norm.ppf(0.9)) ** 2 * low / margin**2))


def test_the_floor_rests_on_the_learned_seed_sd_not_its_inflated_nodes():
    # 14 runs whose GP leaves 3 residual degrees of freedom: the nodes (REML-corrected, chi-square
    # quantiles) put the seed sd near 4.4 deg, a floor of ~60 runs; the floor takes the learned 2
    # deg's plausible low end instead
    strategy = _strategy()
    strategy._used = 14
    model = _FixedModel(32.8, 0.8, 2.0**2, residual_df=3.0)
    model.y = np.zeros(14)
    empty = np.zeros((0, 1))
    outlook = strategy._outlook(model, {"x": np.zeros(1)}, empty, np.zeros(0), 46, 2, 32.62, 1.0, 2.0)
    assert float(np.median(outlook["noise_sd"])) > 3.5  # the nodes are wide, as they should be for S
    assert outlook["floor"] == _chow_floor(2.0, 3.0, 2.0) < 12  # not at the nodes' median
    assert outlook["more"] > 0  # so the search goes on


def test_a_seed_sd_measured_beforehand_pools_with_the_replicates():
    X = np.array([[0.0], [0.0], [0.5], [0.5]])
    y = np.array([33.26, 40.27, 31.04, 37.97])  # two replicate pairs 7 deg apart (the default study, measured)
    alone = Strategy(SimpleNamespace(cfg=None), Options(max_runs=60))
    ss, df = alone._replicates(X, y)
    assert df == 2 and ss == pytest.approx((40.27 - 33.26) ** 2 / 2 + (37.97 - 31.04) ** 2 / 2)
    informed = Strategy(SimpleNamespace(cfg=None), Options(max_runs=60, seed_sd_deg=2.4, seed_sd_df=27))
    ss2, df2 = informed._replicates(X, y)
    assert df2 == 29 and ss2 == pytest.approx(ss + 27 * 2.4**2)
    # the noise ceiling (97.5 % limit) now rules out the 4+ deg the two pairs alone suggest
    assert math.sqrt(informed._noise_ceiling(X, y)) < 4.0 < math.sqrt(ss / df)


def _sequential_pass(offsets, noise_sd: float, margin: float, plan, rng) -> float:
    """Monte Carlo of a sequential TOST, by hand: looks at plan.sizes (cumulative runs), each a TOST
    at plan.nominal_alpha on the runs so far; it passes at the first look whose CI lies within
    +-margin and stops at the first whose CI lies wholly outside."""
    passed = 0
    for offset in offsets:
        draws = rng.normal(offset, noise_sd, plan.most)
        for n in plan.sizes:
            mean, s = draws[:n].mean(), draws[:n].std(ddof=1)
            half = stats.t.ppf(1 - plan.nominal_alpha, n - 1) * s / math.sqrt(n)
            if -margin < mean - half and mean + half < margin:
                passed += 1
                break
            if mean + half < -margin or mean - half > margin:
                break
    return passed / len(offsets)


def test_one_look_where_the_sequential_plan_would_take_most_runs_anyway():
    from demcal.doe.sequential import SequentialPlan

    # seed sd 2, +-1.6 deg, 24 runs left, the set 0.08 off with posterior sd 0.5: the sequential
    # plan would take most of the 24 anyway, so the verification is one look at all of them ...
    noisy = _outlook(32.7, 0.5, 2.0, left=24, margin=1.6)
    assert noisy["one_look"] and noisy["expected_verification_runs"] == 24
    # ... which passes such sets more often than looks from the floor would (by hand, 3000 studies)
    rng = np.random.default_rng(11)
    offsets = rng.normal(0.08, 0.5, 3000)
    single = _sequential_pass(offsets, 2.0, 1.6, SequentialPlan.make(24, 24, 1, ALPHA), rng)
    looks = _sequential_pass(offsets, 2.0, 1.6, SequentialPlan.make(noisy["floor"], 24, 4, ALPHA), rng)
    assert single > looks + 0.015
    # a quiet model (seed sd 0.25, +-0.5 deg): the first look at 5 runs usually decides, so the
    # sequential plan stays (it saves most of the 30 runs left)
    quiet = _outlook(32.65, 0.08, 0.25, left=30, margin=0.5)
    assert not quiet["one_look"] and quiet["expected_verification_runs"] < 10


def test_placement_weight_searches_on_where_the_placement_is_still_unsure():
    """strategy.placement_weight w: the runs one verified calibration costs become N_j / (S_j P_j^w),
    P_j = P(|f - T| < m). A candidate 0.08 deg off with sd 0.6 against m = 1 deg, seed sd 2, 24 runs
    left: the joint chance alone says stop (balanced), the placement weighed once more says search."""
    plain, weighed = (_outlook(32.7, 0.6, 2.0, left=24, used=30, placement_weight=w) for w in (0.0, 1.0))
    assert plain["more"] == 0 and weighed["more"] > 0
    assert weighed["more"] <= 24 - weighed["floor"]  # never into the verification's floor
    assert weighed["now"] == pytest.approx(plain["now"])  # the chance itself is the same
    # stopping now costs the plain N / S divided by P(|f - T| < 1), f - T ~ N(0.08, 0.6^2), by hand
    placed_now = stats.norm.cdf((1.0 - 0.08) / 0.6) - stats.norm.cdf((-1.0 - 0.08) / 0.6)
    assert weighed["cost_now"] == pytest.approx(plain["cost_now"] / placed_now, rel=1e-9)


def test_placement_weight_is_checked():
    assert Options(placement_weight=1.0).placement_weight == 1.0
    for bad in (-0.5, 5.0):
        with pytest.raises(ValueError, match="placement_weight"):
            Options(placement_weight=bad)


def test_profile_noise_posterior_is_the_chi_square_posterior_of_replicate_groups():
    """noise_posterior = "profile": with r runs at each of k settings far apart (the GP fits every
    group's mean freely, its amplitude refitted at each s^2), the profile likelihood of s^2 is the
    within-group one, s^-(N-k) exp(-SS / 2 s^2), so flat in log s^2 the posterior is
    s^2 ~ SS / chi2_{N-k}: its p-quantile SS / chi2_{1-p, N-k} (a textbook result, not the code's)."""
    from demcal.study.strategies.surrogate import NOISE_QUANTILES, PROFILE_GRID, Model, profile_quantiles

    rng = np.random.default_rng(5)
    groups, runs, sd = 8, 4, 1.3
    X = np.repeat(np.arange(groups, dtype=float) * 10.0, runs)[:, None]
    y = np.repeat(rng.normal(30.0, 8.0, groups), runs) + rng.normal(0.0, sd, groups * runs)
    model = Model(X, y, Options(length_scale_bounds=(0.3, 3.0)))
    within = float(sum(np.sum((g - g.mean()) ** 2) for g in y.reshape(groups, runs)))
    df = groups * runs - groups
    got = np.array(profile_quantiles(PROFILE_GRID, model.noise_profile(np.exp(PROFILE_GRID)))) * model.noise_var
    expected = np.array([within / stats.chi2.ppf(1.0 - p, df) for p in NOISE_QUANTILES])
    np.testing.assert_allclose(got, expected, rtol=0.06)
    # the REML-corrected nodes sit well above it: n / (n - tr H) = 32 / 24 on top of an unbiased s^2
    assert model.noise_var * len(y) / model.residual_df > 1.25 * within / df


def test_profile_quantiles_of_a_known_density():
    """A Gaussian profile in log s^2 (mean 0.3, sd 0.5): its quantiles exp(0.3 + 0.5 z_p); a floor
    above every grid point leaves none."""
    from demcal.study.strategies.surrogate import profile_quantiles

    grid = np.linspace(-4.0, 4.0, 401)
    got = profile_quantiles(grid, -0.5 * ((grid - 0.3) / 0.5) ** 2, quantiles=(0.1, 0.5, 0.9))
    np.testing.assert_allclose(got, np.exp(0.3 + 0.5 * stats.norm.ppf([0.1, 0.5, 0.9])), rtol=2e-3)
    assert profile_quantiles(grid, -0.5 * grid**2, floor=math.exp(5.0)) == []
