"""The stage decisions as pure functions: selection, path, best step, edge cases."""

from __future__ import annotations

import pytest

from demcal.study.stages import (
    FactorEffect,
    box_levels,
    choose_ascent_step,
    derive_seed,
    plan_ascent,
    select_significant,
)

RANGES = {"tea_tea_static_friction": (0.8, 1.0), "tea_tea_rolling_friction": (0.01, 0.2),
          "tea_pvc_static_friction": (0.6, 0.8), "tea_tea_restitution": (0.01, 0.09)}
MIDDLES = {k: 0.5 * (a + b) for k, (a, b) in RANGES.items()}
SIG = ["tea_tea_static_friction", "tea_tea_rolling_friction", "tea_pvc_static_friction"]


def paper_plan(**kw):
    # the paper's Table 6 effects: X2 1.92, X3 1.59, X5 0.82 (all positive)
    effects = {"tea_tea_static_friction": 1.92, "tea_tea_rolling_friction": 1.59, "tea_pvc_static_friction": 0.82}
    return plan_ascent(SIG, effects, RANGES, MIDDLES, 5, {}, {}, **kw)[0]


def test_paper_table6_selection():
    # Table 6 p values: X2 0.0016, X3 0.0035, X5 0.0454 significant; X1 0.1464, X4 0.2224, X6 0.4617 not
    table6 = [FactorEffect("X1", 0.53, 3.45, 0.1464), FactorEffect("X2", 1.92, 45.33, 0.0016),
              FactorEffect("X3", 1.59, 31.32, 0.0035), FactorEffect("X4", 0.43, 2.27, 0.2224),
              FactorEffect("X5", 0.82, 8.21, 0.0454), FactorEffect("X6", -0.24, 0.74, 0.4617)]
    chosen, decision = select_significant(table6, selection="alpha", alpha=0.05, top_k=3, max_significant=None,
                                          fallback_top_k=3, override=None)
    assert chosen == ["X2", "X3", "X5"] and "p < 0.05" in decision.reason
    chosen, _ = select_significant(table6, selection="alpha", alpha=0.01, top_k=3, max_significant=None,
                                   fallback_top_k=3, override=None)
    assert chosen == ["X2", "X3"]
    chosen, _ = select_significant(table6, selection="top_k", alpha=0.05, top_k=4, max_significant=None,
                                   fallback_top_k=3, override=None)
    assert chosen == ["X2", "X3", "X5", "X1"]
    chosen, d = select_significant(table6, selection="alpha", alpha=0.05, top_k=3, max_significant=2,
                                   fallback_top_k=3, override=None)
    assert chosen == ["X2", "X3"] and "dropped X5" in d.reason
    chosen, d = select_significant(table6, selection="alpha", alpha=0.001, top_k=3, max_significant=None,
                                   fallback_top_k=2, override=None)
    assert chosen == ["X2", "X3"] and "fell back" in d.reason
    # one factor below alpha (X2 at alpha 0.002): the next largest contributions fill up to the minimum
    chosen, d = select_significant(table6, selection="alpha", alpha=0.002, top_k=3, max_significant=None,
                                   fallback_top_k=3, override=None, min_significant=3)
    assert chosen == ["X2", "X3", "X5"]
    assert "X3 (31.3 %, p = 0.0035), X5 (8.2 %, p = 0.0454)" in d.reason and "min_significant = 3" in d.reason
    chosen, d = select_significant(table6, selection="alpha", alpha=0.002, top_k=3, max_significant=None,
                                   fallback_top_k=3, override=None, min_significant=2)
    assert chosen == ["X2", "X3"]
    # no factor below alpha: the fallback obeys min_significant (a Box-Behnken needs 3) and max_significant
    chosen, d = select_significant(table6, selection="alpha", alpha=0.001, top_k=3, max_significant=None,
                                   fallback_top_k=2, override=None, min_significant=3)
    assert chosen == ["X2", "X3", "X5"] and "raised to screening.min_significant = 3" in d.reason
    chosen, d = select_significant(table6, selection="alpha", alpha=0.001, top_k=3, max_significant=2,
                                   fallback_top_k=4, override=None, min_significant=2)
    assert chosen == ["X2", "X3"] and "lowered to screening.max_significant = 2" in d.reason
    chosen, d = select_significant(table6, selection="alpha", alpha=0.05, top_k=3, max_significant=None,
                                   fallback_top_k=3, override=["X6", "X2"])
    assert chosen == ["X2", "X6"] and d.overridden


def test_default_path_is_the_papers_table7_for_x2_and_x5():
    plan = paper_plan()
    x2 = [plan.point(j)["tea_tea_static_friction"] for j in range(1, 6)]
    x5 = [plan.point(j)["tea_pvc_static_friction"] for j in range(1, 6)]
    assert x2 == [0.8, 0.85, 0.9, 0.95, 1.0] and x5 == [0.6, 0.65, 0.7, 0.75, 0.8]
    assert plan.point(3)["tea_tea_restitution"] == pytest.approx(0.05)  # non-significant: middle level


def test_explicit_path_reproduces_table7_and_its_box_is_table8():
    plan = paper_plan(explicit={"tea_tea_rolling_friction": [0.01, 0.05, 0.10, 0.15, 0.20]})
    x3 = [plan.point(j)["tea_tea_rolling_friction"] for j in range(1, 6)]
    assert x3 == [0.01, 0.05, 0.10, 0.15, 0.20]
    # Table 7 angles -> Eq. 5 errors; least at test 3; Table 8 levels from tests 2 and 4
    angles = {1: 31.21, 2: 32.26, 3: 32.87, 4: 33.32, 5: 35.42}
    errors = {j: abs(a - 32.62) / 32.62 * 100 for j, a in angles.items()}
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=2, chosen_step=None)
    assert (choice.best_step, choice.centre_step, choice.extend_to) == (3, 3, None)
    levels, _ = box_levels(plan, 3, {})
    assert levels == {"tea_tea_static_friction": (0.85, 0.95), "tea_tea_rolling_friction": (0.05, 0.15),
                      "tea_pvc_static_friction": (0.65, 0.75)}


def test_negative_effect_starts_at_the_high_end():
    effects = {"tea_tea_static_friction": -1.0, "tea_tea_rolling_friction": 1.0, "tea_pvc_static_friction": 0.5}
    plan, _ = plan_ascent(SIG, effects, RANGES, MIDDLES, 5, {}, {})
    assert [plan.point(j)["tea_tea_static_friction"] for j in (1, 5)] == [1.0, 0.8]
    levels, _ = box_levels(plan, 2, {})
    assert levels["tea_tea_static_friction"] == (0.9, 1.0)  # sorted low < high


def test_best_step_at_an_end_extends_then_falls_back_to_the_neighbour():
    plan = paper_plan()
    errors = {1: 9.0, 2: 7.0, 3: 5.0, 4: 3.0, 5: 1.0}
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=1, chosen_step=None)
    assert choice.extend_to == 6 and "end of the path" in choice.decision.reason
    errors[6] = 0.5  # still improving, but no extension left
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=1, chosen_step=None)
    assert (choice.best_step, choice.centre_step, choice.extend_to) == (6, 5, None)
    assert "neighbour step 5" in choice.decision.reason
    # the first step: going back would make rolling friction negative -> neighbour
    errors = {1: 1.0, 2: 3.0, 3: 5.0, 4: 7.0, 5: 9.0}
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=2, chosen_step=None)
    assert choice.centre_step == 2 and "physical limits" in choice.decision.reason
    # a failed extension is not tried again
    errors = {1: 9.0, 2: 7.0, 3: 5.0, 4: 3.0, 5: 1.0}
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=2, chosen_step=None,
                                attempted=[1, 2, 3, 4, 5, 6])
    assert choice.extend_to is None and choice.centre_step == 4 and "no result" in choice.decision.reason
    # extension off
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=False, max_extra_steps=2, chosen_step=None)
    assert choice.centre_step == 4 and "extension is off" in choice.decision.reason
    # override
    choice = choose_ascent_step(errors, [1, 2, 3, 4, 5], plan, extend_at_end=True, max_extra_steps=2, chosen_step=3)
    assert choice.centre_step == 3 and choice.decision.overridden


def test_seeds_are_stable_and_distinct():
    assert derive_seed(1, "box_behnken", 13, 0) == derive_seed(1, "box_behnken", 13, 0)
    seeds = {derive_seed(1, "box_behnken", p, 0) for p in range(1, 18)}
    assert len(seeds) == 17 and all(0 <= s < 2**31 for s in seeds)
