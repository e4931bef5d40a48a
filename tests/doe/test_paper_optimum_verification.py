"""Table 7 (Eq. 5), the optimum of Eq. 7 and the verification t-test of section 3.4."""

import numpy as np
import pytest
from doe_helpers import EXAMPLES
from scipy import stats

from demcal.doe import (optimize_to_target, read_table, relative_error_percent, target_desirability,
                        verify_against_target)

PHYSICAL_ANGLE = 32.62  # section 2.4 of the seed paper
EQ7_BOUNDS = np.array([[0.85, 0.95], [0.05, 0.15], [0.65, 0.75]])


def test_table7_relative_errors_eq5():
    t = read_table(EXAMPLES / "paper-steepest-ascent.csv")
    ours = relative_error_percent(t.column("angle"), PHYSICAL_ANGLE)
    printed = t.column("relative_error_percent")
    assert [f"{v:.2f}" for v in ours] == [f"{v:.2f}" for v in printed]
    assert int(np.argmin(ours)) == 2  # Test No. 3 has the smallest error


@pytest.fixture(scope="module")
def optimum(paper_surface):
    return optimize_to_target(paper_surface, PHYSICAL_ANGLE, seed=0)


def test_optimum_in_eq7_bounds_and_on_target(optimum, paper_surface):
    assert optimum.reachable
    assert np.all(optimum.actual >= EQ7_BOUNDS[:, 0] - 1e-12)
    assert np.all(optimum.actual <= EQ7_BOUNDS[:, 1] + 1e-12)
    # predicted at the returned actual setting, through the actual-unit equation
    pred = paper_surface.predict_actual(optimum.actual)[0]
    assert abs(pred - 32.62) <= 0.01
    assert optimum.desirability == pytest.approx(1.0, abs=1e-6)


def test_prediction_interval_is_design_expert_pi(optimum, paper_surface):
    """95% PI = yhat -/+ t(0.975, 7) sqrt(MSE (1 + x'(X'X)^-1 x)), recomputed here."""
    from demcal.doe.surface import model_matrix

    X = model_matrix(paper_surface.coded, paper_surface.powers)
    x0 = model_matrix(optimum.coded[None, :], paper_surface.powers)[0]
    mse = paper_surface.anova_row("Residual").mean_sq
    half = stats.t.ppf(0.975, 7) * np.sqrt(mse * (1 + x0 @ np.linalg.inv(X.T @ X) @ x0))
    lo, hi = optimum.prediction_interval
    assert lo == pytest.approx(optimum.predicted - half, rel=1e-10)
    assert hi == pytest.approx(optimum.predicted + half, rel=1e-10)


def test_paper_optimum_predicts_32_61(paper_surface):
    pred = paper_surface.predict_actual([[0.865, 0.067, 0.737]])[0]
    assert abs(pred - 32.61) <= 0.02


def test_solution_set_is_described(optimum, paper_surface):
    # many distinct settings reach the target; all are on target and inside the box
    assert optimum.n_distinct >= 5
    for s in optimum.solutions:
        assert abs(s.predicted - 32.62) < 1e-6
        assert np.all(np.abs(s.coded) <= 1 + 1e-12)
    coded = np.array([s.coded for s in optimum.solutions])
    assert np.min(np.linalg.norm(coded[:, None] - coded[None], axis=2) + np.eye(len(coded)) * 9) > 0.05
    # ranked by prediction SE among equal desirability
    se = [s.prediction_se for s in optimum.solutions]
    assert se == sorted(se)
    # the paper's optimum (coded -0.7, -0.66, 0.74) lies inside the reported factor ranges
    paper_coded = np.array([-0.7, -0.66, 0.74])
    r = optimum.factor_ranges_coded
    assert np.all(paper_coded >= r[:, 0] - 1e-9) and np.all(paper_coded <= r[:, 1] + 1e-9)
    assert "2-dimensional surface" in optimum.description


def test_unreachable_target_gives_the_closest_extreme(paper_surface):
    # the fitted maximum inside the box is below 34.56 (the largest run); a target at the
    # upper desirability limit cannot be met -> best point is the box maximum of yhat
    o = optimize_to_target(paper_surface, 34.56, seed=1)
    assert not o.reachable
    grid = np.stack(np.meshgrid(*[np.linspace(-1, 1, 21)] * 3), -1).reshape(-1, 3)
    assert o.predicted >= paper_surface.predict(grid).max() - 1e-6
    assert 0 <= o.desirability < 1


def test_target_desirability_design_expert_ramps():
    d = target_desirability([32.25, 32.435, 32.62, 33.59, 34.56, 35.0], 32.62, 32.25, 34.56)
    np.testing.assert_allclose(d, [0.0, 0.5, 1.0, 0.5, 0.0, 0.0])


def test_target_outside_limits_is_an_error(paper_surface):
    from demcal.errors import DemcalError

    with pytest.raises(DemcalError, match="target"):
        optimize_to_target(paper_surface, 40.0)


VERIFICATION = [32.21, 32.74, 32.83, 32.56, 32.33]  # section 3.4 of the seed paper


def test_verification_t_test_p_0506_and_error_028():
    v = verify_against_target(VERIFICATION, PHYSICAL_ANGLE)
    assert f"{v.p:.3f}" == "0.506"
    assert f"{v.reported_mean:.2f}" == "32.53"
    assert f"{v.reported_relative_error_percent:.2f}" == "0.28"
    # the unrounded mean 32.534 gives 0.26 %: the paper rounded the mean first
    assert f"{v.relative_error_percent:.2f}" == "0.26"
    assert not v.significant
    ref = stats.ttest_1samp(VERIFICATION, PHYSICAL_ANGLE)
    assert v.t == pytest.approx(ref.statistic, rel=1e-12)


def test_verification_csv_example():
    t = read_table(EXAMPLES / "paper-verification.csv")
    np.testing.assert_allclose(t.column("angle"), VERIFICATION)


def test_welch_against_physical_replicates():
    phys = [32.1, 33.0, 32.8, 32.4, 32.9, 32.5, 32.7, 32.6, 32.3, 32.9]
    v = verify_against_target(VERIFICATION, physical_replicates=phys)
    ref = stats.ttest_ind(VERIFICATION, phys, equal_var=False)
    assert v.welch_t == pytest.approx(ref.statistic, rel=1e-12)
    assert v.welch_p == pytest.approx(ref.pvalue, rel=1e-10)
    assert v.target == pytest.approx(np.mean(phys))


def test_relative_error_eq5_hand_value():
    assert relative_error_percent(31.21, 32.62) == pytest.approx(1.41 / 32.62 * 100)


def test_nearest_centre_solution(optimum, paper_surface):
    near = optimum.nearest_centre
    assert abs(paper_surface.predict(near.coded)[0] - 32.62) < 1e-6
    norms = [np.linalg.norm(s.coded) for s in optimum.solutions]
    assert np.linalg.norm(near.coded) <= min(norms) + 1e-9
    # a dense grid of on-target points confirms nothing on target is closer to the centre
    g = np.linspace(-1, 1, 41)
    Z = np.stack(np.meshgrid(g, g, g), -1).reshape(-1, 3)
    on = Z[np.abs(paper_surface.predict(Z) - 32.62) < 0.01]
    assert np.linalg.norm(near.coded) <= np.linalg.norm(on, axis=1).min() + 0.02
