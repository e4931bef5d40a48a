"""The equivalence test (TOST) against hand-computed values and scipy's one-sided t-tests; the
t-test's and the TOST's warning for identical values (sd 0)."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest
from scipy import stats

from demcal.doe import (VerificationWarning, equivalence_runs_needed, equivalence_test,
                        verify_against_target)
from demcal.errors import DemcalError

PAPER_VERIFICATION = [32.21, 32.74, 32.83, 32.56, 32.33]  # section 3.4 of the seed paper
PHYSICAL = 32.62


def student_t4_cdf(t: float) -> float:
    """Closed form of Student's t CDF for 4 degrees of freedom:
    F(t) = 1/2 + (3/8) u (1 - u^2 / 12 * 4 / 4) with u = t / sqrt(1 + t^2/4) ... written out:
    F(t) = 1/2 + 3/8 * t / sqrt(1 + t^2/4) * (1 - t^2 / (12 (1 + t^2/4)))."""
    s = 1.0 + t * t / 4.0
    return 0.5 + 3.0 / 8.0 * t / math.sqrt(s) * (1.0 - t * t / (12.0 * s))


def test_tost_of_the_papers_verification_runs_by_hand():
    # mean 32.534; deviations -0.324 0.206 0.296 0.026 -0.204; sum of squares 0.27732
    mean, ss = 32.534, 0.27732
    sd = math.sqrt(ss / 4)  # 0.263306
    se = sd / math.sqrt(5)  # 0.117754
    t_lower = (mean - (PHYSICAL - 0.5)) / se  # 0.414 / se = 3.51580
    t_upper = (mean - (PHYSICAL + 0.5)) / se  # -0.586 / se = -4.97648
    p_lower = 1 - student_t4_cdf(t_lower)
    p_upper = student_t4_cdf(t_upper)
    result = equivalence_test(PAPER_VERIFICATION, PHYSICAL, 0.5)
    assert result.mean == pytest.approx(mean, abs=1e-12)
    assert result.sd == pytest.approx(sd, rel=1e-9)
    assert round(result.t_lower, 4) == 3.5158 and result.t_lower == pytest.approx(t_lower, rel=1e-9)
    assert round(result.t_upper, 4) == -4.9765 and result.t_upper == pytest.approx(t_upper, rel=1e-9)
    assert result.p_lower == pytest.approx(p_lower, rel=1e-9)
    assert result.p_upper == pytest.approx(p_upper, rel=1e-9)
    assert result.p == pytest.approx(max(p_lower, p_upper), rel=1e-9)
    assert round(result.p, 3) == 0.012  # the figure the team's note quotes
    assert result.equivalent and result.decision == "equivalent" and result.warning is None
    # the 90 % CI: mean -+ t(0.95, 4) se, t(0.95, 4) = 2.131847 (printed tables)
    assert result.ci_tost == pytest.approx((mean - 2.131847 * se, mean + 2.131847 * se), abs=1e-5)
    assert result.ci95 == pytest.approx((mean - 2.776445 * se, mean + 2.776445 * se), abs=1e-5)


@pytest.mark.parametrize("values, target, margin", [
    (PAPER_VERIFICATION, PHYSICAL, 0.25),
    (PAPER_VERIFICATION, PHYSICAL, 1.0),
    ([41.2, 44.0, 38.5, 47.9, 35.1, 42.2, 39.9], 32.62, 2.0),
    ([33.1, 31.9, 32.8, 34.0, 32.2, 31.5, 33.3, 32.9, 32.0, 33.6], 32.62, 2.0),
])
def test_tost_equals_two_one_sided_scipy_tests(values, target, margin):
    result = equivalence_test(values, target, margin)
    lower = stats.ttest_1samp(values, target - margin, alternative="greater")
    upper = stats.ttest_1samp(values, target + margin, alternative="less")
    assert result.t_lower == pytest.approx(lower.statistic, rel=1e-10)
    assert result.t_upper == pytest.approx(upper.statistic, rel=1e-10)
    assert result.p == pytest.approx(max(lower.pvalue, upper.pvalue), rel=1e-10)
    # equivalent exactly when the (1 - 2 alpha) CI lies inside the margin
    ci = stats.ttest_1samp(values, target).confidence_interval(0.90)
    assert result.ci_tost == pytest.approx((ci.low, ci.high), rel=1e-12)
    inside = target - margin < ci.low and ci.high < target + margin
    assert result.equivalent == inside
    ci95 = stats.ttest_1samp(values, target).confidence_interval(0.95)
    assert result.ci95 == pytest.approx((ci95.low, ci95.high), rel=1e-12)


def test_decisions_equivalent_not_equivalent_undecided():
    assert equivalence_test(PAPER_VERIFICATION, PHYSICAL, 0.5).decision == "equivalent"
    # a noisy model 10 deg off: the CI lies wholly above the margin
    far = equivalence_test([41.2, 44.0, 38.5, 47.9, 35.1, 42.2, 39.9], PHYSICAL, 2.0)
    assert far.decision == "not equivalent" and far.non_equivalent and not far.equivalent
    # a noisy model on target, too few runs: undecided
    few = equivalence_test([30.1, 36.2, 33.0, 29.5, 34.6], PHYSICAL, 2.0)
    assert few.decision == "undecided"


def test_the_t_test_and_tost_answer_different_questions():
    """A quiet model 0.2 deg off fails the t-test yet is equivalent within 0.5 deg; a noisy model
    3 deg off passes the t-test yet is not shown equivalent within 2 deg."""
    quiet = [32.85, 32.80, 32.86, 32.79, 32.83]
    assert verify_against_target(quiet, PHYSICAL).p < 0.05
    assert equivalence_test(quiet, PHYSICAL, 0.5).equivalent
    noisy = [30.2, 41.9, 35.0, 28.4, 42.6]
    assert verify_against_target(noisy, PHYSICAL).p > 0.05
    assert not equivalence_test(noisy, PHYSICAL, 2.0).equivalent


def test_identical_values_warn_instead_of_a_silent_infinite_t():
    with pytest.warns(VerificationWarning, match="identical"):
        ttest = verify_against_target([33.0, 33.0, 33.0], PHYSICAL)
    assert ttest.warning and "identical" in ttest.warning and "seed" in ttest.warning
    assert ttest.to_dict()["warning"] == ttest.warning and "Warning:" in ttest.summary()
    with pytest.warns(VerificationWarning):
        on_target = verify_against_target([32.62, 32.62], PHYSICAL)
    assert math.isnan(on_target.t) and on_target.p == 1.0
    with pytest.warns(VerificationWarning):
        tost = equivalence_test([33.0, 33.0, 33.0], PHYSICAL, 0.5)
    assert tost.warning and tost.sd == 0 and tost.ci_tost == (33.0, 33.0)
    with pytest.warns(VerificationWarning):
        assert not equivalence_test([34.0, 34.0], PHYSICAL, 0.5).equivalent
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert equivalence_test(PAPER_VERIFICATION, PHYSICAL, 0.5).warning is None  # no warning with spread


@pytest.mark.parametrize("kwargs, field", [
    ({"values": [33.0], "target": 32.62, "margin": 1.0}, "values"),
    ({"values": [33.0, float("nan")], "target": 32.62, "margin": 1.0}, "values"),
    ({"values": [33.0, 32.0], "target": 32.62, "margin": 0.0}, "verification.margin_deg"),
    ({"values": [33.0, 32.0], "target": 32.62, "margin": float("inf")}, "verification.margin_deg"),
    ({"values": [33.0, 32.0], "target": 32.62, "margin": 1.0, "alpha": 0.5}, "verification.alpha"),
])
def test_bad_inputs_name_the_field(kwargs, field):
    with pytest.raises(DemcalError, match=f"^{field}:"):
        equivalence_test(**kwargs)


def test_runs_needed_follows_the_normal_approximation_and_simulation():
    # Chow et al.: n = (z_0.95 + z_0.9)^2 sd^2 / margin^2 at zero bias
    assert equivalence_runs_needed(5.4, 2.0) == math.ceil(((1.644854 + 1.281552) * 5.4 / 2.0) ** 2)
    assert equivalence_runs_needed(2.5, 2.0, bias=0.5) == math.ceil(((1.644854 + 0.841621) * 2.5 / 1.5) ** 2)
    assert equivalence_runs_needed(1.0, 0.5, bias=0.6) >= 10**9
    # the approximation's power, checked by simulating TOSTs at that n (zero bias: >= 0.8)
    rng = np.random.default_rng(0)
    n = equivalence_runs_needed(2.0, 1.5)
    passed = [equivalence_test(rng.normal(0.0, 2.0, n), 0.0, 1.5).equivalent for _ in range(400)]
    assert 0.72 <= np.mean(passed) <= 0.95
