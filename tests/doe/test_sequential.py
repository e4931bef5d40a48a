"""The group-sequential TOST (demcal.doe.sequential): Pocock's boundary against its published
constants, the looks' plan, and the false-pass rate at the margin edge by Monte Carlo."""

import pytest
from scipy import stats

from demcal.doe.sequential import SequentialPlan, planned_looks, pocock_constant, sequential_pass_rate
from demcal.errors import DemcalError

# Jennison & Turnbull (2000), Group Sequential Methods, Table 2.1: Pocock's C_P(K, alpha) for K
# equally spaced looks, two-sided tests
POCOCK_TABLE = {0.05: (1.960, 2.178, 2.289, 2.361, 2.413), 0.10: (1.645, 1.875, 1.992, 2.067, 2.122)}


@pytest.mark.parametrize("alpha", sorted(POCOCK_TABLE))
def test_pocock_constants_match_the_published_table(alpha):
    for k, published in enumerate(POCOCK_TABLE[alpha], start=1):
        assert pocock_constant(range(1, k + 1), alpha, sides=2) == pytest.approx(published, abs=1.5e-3)


def test_one_sided_constant_is_the_two_sided_one_at_twice_alpha():
    # P(max Z > c) = alpha and P(max |Z| > c) = 2 alpha differ only by the chance of crossing both ways
    assert pocock_constant([1, 2, 3], 0.05, sides=1) == pytest.approx(POCOCK_TABLE[0.10][2], abs=1.5e-3)
    # Potvin et al. (2008) method B: two stages of a TOST at the nominal 0.0294 (Pocock, 2 looks, 0.05 two-sided)
    assert 2 * stats.norm.sf(pocock_constant([1, 2], 0.05, sides=2)) == pytest.approx(0.0294, abs=2e-4)


def test_the_plan_doubles_then_ends_at_most():
    assert planned_looks(5, 43, 4) == [5, 10, 20, 43]
    assert planned_looks(5, 12, 4) == [5, 10, 12]
    assert planned_looks(5, 43, 1) == [5]  # one look: the fixed-size TOST of `runs`
    one = SequentialPlan.make(5, 43, 1, 0.05)
    assert one.nominal_alpha == 0.05 and one.sizes == (5,)
    four = SequentialPlan.make(5, 43, 4, 0.05)
    assert 0.01 < four.nominal_alpha < SequentialPlan.make(5, 43, 2, 0.05).nominal_alpha < 0.05


def test_bad_looks_are_refused():
    with pytest.raises(DemcalError):
        pocock_constant([5, 5], 0.05)
    with pytest.raises(DemcalError):
        pocock_constant([5, 10], 0.7)


@pytest.mark.parametrize("sd, margin, most", [(2.0, 1.6, 43), (5.0, 4.0, 24)])
def test_error_spending_holds_the_false_pass_rate_at_the_margin_edge(sd, margin, most):
    spent = SequentialPlan.make(5, most, 4, 0.05)
    unspent = SequentialPlan(5, most, 99, 0.05, (), 0.05)  # every look at alpha: the rule before
    at_edge, _ = sequential_pass_rate(margin, sd, margin, spent, draws=20000, batch=2, seed=3)
    inflated, _ = sequential_pass_rate(margin, sd, margin, unspent, draws=20000, batch=2, seed=3)
    assert at_edge < 0.058  # alpha 0.05 and ~3 Monte Carlo se (0.0015)
    assert inflated > 0.09  # the same looks without spending pass a set on the edge twice as often
    on_target, runs = sequential_pass_rate(0.0, sd, margin, spent, draws=4000, batch=2, seed=4)
    assert on_target > 0.9 and runs < most  # still powerful on target, and it stops early
