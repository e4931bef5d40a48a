"""Verification of a calibrated set at seeds the study never used (both strategies).

Both tests are computed and stored: the paper's one-sample t-test (with `target.replicates_deg`
also Welch's two-sample test) and the equivalence test (TOST) against target +- margin_deg with
the 95 % CI of the mean. `verification.test` (default: the strategy's) decides `verified`.
The equivalence test is sequential: `runs` first; while the (1 - 2 alpha') CI straddles a margin
edge, more runs (as many as the normal approximation says the TOST needs at the observed sd and
bias, at least one batch, at most doubling the runs before the last look) up to `max_runs` or the
strategy's remaining budget, at most `verification.looks` looks. A strategy that measured the
seed noise may plan the first look's size and the number of looks before the first run
(`Strategy.verification_design`). Every look tests at the same
nominal level alpha' < alpha that spends alpha over the planned looks (Pocock's boundary,
`demcal.doe.sequential`), so a set on the margin edge passes with chance alpha, not once per look.

A strategy's design may also ask for a check of the seed noise it measured (`NoiseCheck`) on the
first runs: where their spread is too large for it, the verification stops there untested
(`VerificationRecord.returned`) and the study hands those runs back to the strategy, which searches
again (`Strategy.search_again`) and is verified once more at seeds after them. No test is made at
the check, so a set on the margin edge passes with chance at most alpha (1 + P(return)) <= 2 alpha.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

from scipy import stats

from demcal.study.core import StudyCore, StudyStopped
from demcal.study.records import (Calibration, DesignPoint, NoiseCheck, VerificationDesign, VerificationRecord,
                                  jsonable)
from demcal.study.stages import Decision

STAGE = "verification"


def fresh_seeds(core: StudyCore, n: int, first_point: int = 1) -> dict[tuple[int, int], int]:
    """Seeds of verification points first_point..first_point + n - 1: derived from the study seed as
    every other run's, and checked against every seed another stage used and an earlier
    verification's (its points before first_point; a collision takes the next derivation)."""
    used = core.seeds_used(except_stage=STAGE)
    seeds: dict[tuple[int, int], int] = {}
    taken: set[int] = {r.seed for r in core.stored_runs(STAGE) if r.point < first_point}
    for point in range(first_point, first_point + n):
        attempt = 0
        seed = core.seed(STAGE, point, 0)
        while seed in used or seed in taken:
            attempt += 1
            seed = core.seed(f"{STAGE}#{attempt}", point, 0)
        seeds[(point, 0)] = seed
        taken.add(seed)
    return seeds


def noise_check_figures(values: Sequence[float], check: NoiseCheck) -> dict:
    """The check's posterior predictive p: the mean over the strategy's seed-sd nodes of
    P(chi2_{n-1} >= (n - 1) s^2 / sd^2), s the sd of the n runs (their variance's sampling
    distribution at each node)."""
    n = len(values)
    mean = sum(values) / n
    var = sum((v - mean) ** 2 for v in values) / (n - 1)
    p = sum(float(stats.chi2.sf((n - 1) * var / sd**2, n - 1)) for sd in check.noise_sd_deg) / len(check.noise_sd_deg)
    return {"n": n, "sd_deg": var**0.5, "mean_deg": mean, "p": p, "level": check.level,
            "strategy_sd_deg": list(check.noise_sd_deg), "returned": p < check.level}


def run_verification(core: StudyCore, calibration: Calibration, *, budget: int | None = None,
                     batch: int = 1, design: VerificationDesign | None = None, first_point: int = 1,
                     earlier: Sequence[Decision] = ()) -> VerificationRecord:
    from demcal.doe import (VerificationWarning, equivalence_runs_needed, equivalence_test, relative_error_percent,
                            verify_against_target)
    from demcal.doe.sequential import SequentialPlan
    from demcal.doe.verify import NEVER_ENOUGH_RUNS

    cfg = core.cfg
    target = cfg.target.value_deg
    test = cfg.verification_test
    margin = cfg.margin_deg
    alpha = cfg.verification.alpha
    first = cfg.verification.runs
    most = cfg.verification_max_runs if test == "equivalence" else first
    if test == "equivalence" and cfg.verification.max_runs is None and budget is not None:
        most = max(first, budget)  # no limit of its own: whatever the strategy's budget leaves
    decisions: list[Decision] = [*earlier,
                                 Decision("equivalence margin", margin, f"+-{margin:g} deg: {cfg.margin_source()}")]
    n_looks = cfg.verification.looks if test == "equivalence" else 1
    every_run_left = False  # the strategy asked for one look at every run the verification may take
    if test == "equivalence" and design is not None:
        # planned by the strategy from what it measured, before any verification run
        if design.looks < n_looks:
            decisions.append(Decision("looks", int(design.looks), design.reason))
            n_looks, every_run_left = int(design.looks), design.looks == 1
        if design.first > first and not every_run_left:
            decisions.append(Decision("first look", int(design.first), design.reason))
            first = int(min(design.first, most))
    if budget is not None and budget < most:
        limit = max(budget, min(2, most))
        decisions.append(Decision("verification budget", limit,
                                  f"the strategy's budget leaves {budget} run(s) for verification "
                                  f"(verification.max_runs = {most})"))
        most = limit
        first = min(first, most)
    if every_run_left:
        first = most
    plan = SequentialPlan.make(first, most, n_looks, alpha)
    nominal = plan.nominal_alpha
    if plan.looks > 1:
        decisions.append(Decision("error spending", nominal, (
            f"at most {plan.looks} looks (planned at {', '.join(map(str, plan.sizes))} runs), each TOST at the nominal "
            f"level {nominal:.4g} so that the chance any look passes a set on the margin edge is {alpha:g} (Pocock)")))
    params = calibration.params
    check = design.check if test == "equivalence" and design is not None else None
    checked: dict | None = None  # the figures of the last noise check that passed

    def noise_checked(results: list) -> VerificationRecord | None:
        """The check on the runs so far; a record that returns them to the strategy where it fails."""
        nonlocal checked
        values = [r.angles[0] for r in results if r.finished]
        if len(values) < 2 or most - len(results) < check.keep:
            return None
        figures = noise_check_figures(values, check)
        if not figures["returned"]:
            checked = figures
            return None
        reason = (f"the first {len(values)} verification runs spread with sd {figures['sd_deg']:.3g} deg (mean "
                  f"{figures['mean_deg']:.3f} deg): too wide for the seed sd the search measured ("
                  + ", ".join(f"{v:.3g}" for v in check.noise_sd_deg) + f" deg; posterior predictive p = "
                  f"{figures['p']:.3g} < {check.level:g}). {check.reason}; untested, they go back to the search as "
                  "replicates of this set, and its next set is verified at seeds after them")
        core.log(f"verification: {reason}")
        return VerificationRecord(params=dict(params), values_deg=tuple(values), test=test, t_test={},
                                  equivalence={}, margin_deg=margin, verified=False, points=tuple(results),
                                  decisions=(*decisions, Decision("noise check", "returned", reason)),
                                  returned=True, noise_check=jsonable(figures))

    if check is not None:  # before the first look: at check.runs, then doubling, while runs stay for a return
        k = max(2, check.runs)
        while k < first:
            results = core.evaluate(STAGE, [DesignPoint(first_point + i, params, 1) for i in range(k)],
                                    seeds=fresh_seeds(core, k, first_point))
            back = noise_checked(results)
            if back is not None:
                return back
            k *= 2
    n = first
    looks: list[dict] = []
    while True:
        seeds = fresh_seeds(core, n, first_point)
        points = [DesignPoint(first_point + i, params, 1) for i in range(n)]
        results = core.evaluate(STAGE, points, seeds=seeds)
        values = [r.angles[0] for r in results if r.finished]
        if len(values) < 2:
            raise StudyStopped("fewer than 2 verification runs have a result; a t-test needs 2 or more",
                               field=f"stage.{STAGE}")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", VerificationWarning)  # recorded as a decision below
            tost = equivalence_test(values, target, margin, alpha=nominal)
        looks.append({"n": len(values), "mean": tost.mean, "ci_tost": list(tost.ci_tost), "p": tost.p,
                      "nominal_alpha": nominal, "decision": tost.decision})
        if check is not None and test == "equivalence" and tost.decision == "undecided" and n < most \
                and len(looks) < plan.looks:  # a look that goes on: the noise check first
            back = noise_checked(results)
            if back is not None:
                return back
        if (test != "equivalence" or tost.decision != "undecided" or n >= most or tost.warning
                or len(looks) >= plan.looks):
            break
        needed = equivalence_runs_needed(tost.sd, margin, bias=tost.mean - target, alpha=nominal)
        new_n = plan.next_size(len(looks), len(values), tost.mean - target, tost.sd, margin, batch)
        last = len(looks) + 1 >= plan.looks
        decisions.append(Decision("more verification runs", new_n, (
            f"after {len(values)} runs the {100 * (1 - 2 * nominal):.4g} % CI {tost.ci_tost[0]:.3f}..{tost.ci_tost[1]:.3f} "
            f"deg straddles an edge of {target:g} +- {margin:g}: undecided; at sd {tost.sd:.3g} and mean "
            f"{tost.mean:.3f} " + (f"the TOST needs about {needed} runs (80 % power)" if needed < NEVER_ENOUGH_RUNS else
                                   "the mean lies outside the margin (only more runs can say whether it truly does)")
            + f": running {new_n} "
            + ("(the last look, at most " + str(most) + ")" if last else
               f"(look {len(looks) + 1} of at most {plan.looks}: at most twice the runs so far, at most {most})"))))
        core.log(f"verification: {decisions[-1].reason}")
        n = new_n
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", VerificationWarning)
        ttest = verify_against_target(values, target, physical_replicates=cfg.target.replicates_deg or None,
                                      alpha=alpha)
    t_dict = jsonable(ttest.to_dict())
    welch = ttest.welch_p
    p_t = float(welch) if welch is not None else float(ttest.p)
    which = "Welch two-sample t-test against the physical replicates" if welch is not None else "one-sample t-test"
    t_agrees = p_t > alpha
    t_reason = (f"{which}: p = {p_t:.3g} {'>' if t_agrees else '<='} {alpha}: the simulated angle "
                f"{'does not differ' if t_agrees else 'differs'} significantly from the physical {target:g} deg "
                f"(mean {ttest.mean:.3f} deg, relative error {ttest.relative_error_percent:.2f} %)")
    level = 100 * (1 - 2 * nominal)
    spent = (f" (look {len(looks)} of at most {plan.looks}, each at the nominal level {nominal:.4g}: {alpha:g} "
             "spent over the looks)") if plan.looks > 1 else ""
    e_reason = (f"equivalence test (TOST) against {target:g} +- {margin:g} deg, {len(values)} runs: mean "
                f"{tost.mean:.3f} deg, 95 % CI {tost.ci95[0]:.3f}..{tost.ci95[1]:.3f}, {level:.4g} % CI "
                f"{tost.ci_tost[0]:.3f}..{tost.ci_tost[1]:.3f}, p = {tost.p:.3g}{spent}: {tost.decision}")
    if tost.decision == "undecided":
        more = equivalence_runs_needed(tost.sd, margin, bias=tost.mean - target, alpha=nominal)
        why = (f"after {len(values)} runs, the most allowed" if n >= most else
               f"at the last of {plan.looks} looks (verification.looks)")
        if more < NEVER_ENOUGH_RUNS:
            e_reason += (f" (the CI is still too wide {why}; about {more} runs would decide at sd {tost.sd:.3g}: "
                         f"raise verification.max_runs{' or strategy.max_runs' if budget is not None else ''})")
        else:  # no number of runs is expected to pass: the set itself is off
            e_reason += (f" (the CI is still too wide {why}, and its mean lies outside the margin: more runs are "
                         "not expected to pass; the calibrated set is off target)")
    if test == "equivalence":
        verified = tost.equivalent
        reason = e_reason + f"; the paper's {which} is reported beside it (p = {p_t:.3g})"
    else:
        verified = t_agrees
        reason = t_reason + f"; the equivalence test is reported beside it ({tost.decision} within +-{margin:g} deg)"
    if tost.warning:
        verified = False
        decisions.append(Decision("verification spread", 0.0, tost.warning))
        reason = f"not verified: {tost.warning}. " + reason
    decisions.append(Decision("verified", verified, reason))
    core.log(f"verification: {reason}")
    rows = [r.row(relative_error_pct=float(relative_error_percent(r.angles[0], target)) if r.finished else None)
            for r in results]
    if checked is not None:
        decisions.insert(len(decisions) - 1, Decision("noise check", "passed", (
            f"the first {checked['n']} verification runs spread with sd {checked['sd_deg']:.3g} deg, as the search "
            f"measured (posterior predictive p = {checked['p']:.3g} >= {check.level:g})")))
    record = VerificationRecord(params=dict(params), values_deg=tuple(values), test=test, t_test=t_dict,
                                equivalence=jsonable(tost.to_dict()), margin_deg=margin, verified=verified,
                                points=tuple(results), decisions=tuple(decisions), noise_check=jsonable(checked))
    core.save_stage(STAGE, {**record.summary(), "target_deg": target, "runs": rows, "looks": looks,
                            "t_test_reason": t_reason, "equivalence_reason": e_reason}, decisions)
    return record


