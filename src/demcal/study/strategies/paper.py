"""The seed paper's chain: Plackett-Burman screening -> steepest ascent -> Box-Behnken ->
quadratic fit (Eq. 6) -> the optimum whose predicted angle is the target (Eq. 7).

Its options are the config's [screening], [steepest_ascent], [box_behnken] and [optimum] tables
(`[strategy] name = "paper"` takes no other key). Verification (the paper's t-test by default)
is the core's. New beside the paper: a decision that flags a surface the paper would not have
used (model p >= 0.05, or a significant lack of fit) and says what would help.
"""

from __future__ import annotations

import math
from typing import Any, Literal

import numpy as np
from pydantic import BaseModel, ConfigDict

from demcal.errors import DemcalError
from demcal.study.config import physical_limits
from demcal.study.core import StudyStopped
from demcal.study.records import Calibration, DesignPoint, ScreeningRecord, jsonable
from demcal.study.screening import run_screening
from demcal.study.stages import (AscentPlan, Decision, box_levels, choose_ascent_step, plan_ascent,
                                 response_design_kind)
from demcal.study.strategies import Strategy as _Strategy


class Options(BaseModel):
    """`[strategy] name = "paper"`; the chain's settings live in its classic tables."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    name: Literal["paper"] = "paper"


class Strategy(_Strategy):
    name = "paper"
    Options = Options
    default_test = "t-test"  # the paper's section 3.4
    stages = ("screening", "steepest_ascent", "box_behnken", "optimum")

    def calibrate(self) -> Calibration:
        screening = run_screening(self.core)
        plan, centre_step = self._steepest_ascent(screening)
        surface, box, adequacy = self._response_surface(plan, centre_step, screening)
        optimum, predicted = self._optimum(surface, box)
        params = {name: {**plan.fixed, **optimum}[name] for name in self.cfg.factor_names}
        runs = sum(len(p.runs) for p in screening.points) + self._runs_used
        return Calibration(params=params, calibrated=tuple(screening.significant), predicted_deg=predicted,
                           uncertainty={"surface": adequacy}, runs_used=runs)

    # --- steepest ascent (section 3.2, Table 7) --------------------------------------------------

    def _steepest_ascent(self, screening: ScreeningRecord) -> tuple[AscentPlan, int]:
        from demcal.doe import relative_error_percent

        cfg, sa, core = self.cfg, self.cfg.steepest_ascent, self.core
        significant = list(screening.significant)
        ranges = {f.name: (f.low, f.high) for f in cfg.factors}
        plan, decisions = plan_ascent(significant, screening.effects, ranges, cfg.middle_levels(), sa.steps,
                                      sa.step_sizes, sa.start, sa.path)
        planned = list(range(1, sa.steps + 1))
        steps = list(planned)
        while True:
            points = [DesignPoint(j, plan.point(j), cfg.study.replicates_per_point) for j in steps]
            results = core.evaluate("steepest_ascent", points)
            # Eq. 5 of the seed paper: Y = |theta' - theta| / theta x 100 %
            errors = {r.point: float(relative_error_percent(r.mean, core.target)) for r in results if r.finished}
            choice = choose_ascent_step(errors, planned, plan, extend_at_end=sa.extend_at_end,
                                        max_extra_steps=sa.max_extra_steps, chosen_step=sa.chosen_step,
                                        attempted=steps)
            decisions.append(choice.decision)
            if choice.extend_to is None:
                break
            core.log(f"steepest ascent: {choice.decision.reason}")
            steps = sorted(set(steps) | {choice.extend_to})
        if choice.centre_step is None:
            raise StudyStopped("no steepest-ascent run has a result; fix the failures and run the same command again",
                               field="stage.steepest_ascent")
        core.log(f"steepest ascent: centre step {choice.centre_step} -- {choice.decision.reason}")
        self._runs_used = sum(len(r.runs) for r in results)
        core.save_stage("steepest_ascent", {
            "factors": list(plan.factors), "runs": [r.row(step=r.point, relative_error_pct=errors.get(r.point))
                                                    for r in results],
            "best_step": choice.best_step, "centre_step": choice.centre_step, "target_deg": core.target,
            "fixed": plan.fixed}, decisions)
        return plan, choice.centre_step

    # --- Box-Behnken and the quadratic model (section 3.3, Tables 8-10, Eq. 6) -----------------------

    def _response_surface(self, plan: AscentPlan, centre_step: int, screening: ScreeningRecord):
        from demcal.doe import Factor, box_behnken, central_composite

        cfg, core = self.cfg, self.core
        levels, level_decision = box_levels(plan, centre_step, cfg.box_behnken.levels)
        for name, (low, high) in levels.items():
            lowest, highest = physical_limits(name)
            if low < lowest or high > highest:
                raise DemcalError(f"the Box-Behnken levels of {name} ({low:g}..{high:g}) leave its physical limits "
                                  f"{lowest:g}..{highest:g}; choose another steepest_ascent.chosen_step or set "
                                  f"box_behnken.levels.{name}", field="box_behnken.levels")
        names = list(plan.factors)
        kind, kind_decision = response_design_kind(len(names))
        box = [Factor(n, levels[n][0], levels[n][1], cfg.factor_code(n)) for n in names]
        if kind == "box_behnken":
            design = box_behnken(box, n_center=cfg.box_behnken.center_points)
        else:
            design = central_composite(box, alpha="face", n_center=cfg.box_behnken.center_points)
        points = [DesignPoint(i + 1, {**plan.fixed, **{n: float(design.actual[i, j]) for j, n in enumerate(names)}},
                              cfg.study.replicates_per_point) for i in range(design.n_runs)]
        results = core.evaluate("box_behnken", points)
        self._runs_used += sum(len(r.runs) for r in results)
        used = [i for i, r in enumerate(results) if r.finished]
        coded = np.asarray(design.coded)[used]
        response = np.array([results[i].mean for i in used])
        decisions = [level_decision, kind_decision]
        if len(used) < len(points):
            decisions.append(Decision("runs used in the fit", len(used),
                                      f"{len(points) - len(used)} run(s) failed; fitted on the others"))
        surface, model, why = self._fit_surface(coded, response, box, failed=len(points) - len(used))
        decisions.append(Decision("model", model, why))
        adequacy = surface_adequacy(surface, cfg.box_behnken.center_points, core.target)
        decisions.append(adequacy)
        if not adequacy.value["adequate"]:
            core.log(f"response surface: {adequacy.reason}")
        coded_by_point = {i + 1: {f.label: float(design.coded[i, j]) for j, f in enumerate(box)}
                          for i in range(design.n_runs)}
        core.save_stage("box_behnken", {
            "design": kind, "factors": {f.name: {"code": f.label, "low": f.low, "high": f.high, "centre": f.centre}
                                        for f in box},
            "fixed": plan.fixed, "runs": [r.row(coded=coded_by_point[r.point]) for r in results],
            "analysis": surface.to_dict(), "interacting_pairs": _interacting_pairs(surface)}, decisions)
        core.log(f"response surface: R2 = {surface.r2:.4f}, model p = {surface.model_p:.3g}")
        return surface, box, adequacy.value

    def _fit_surface(self, coded, response, box, failed: int):
        """The paper's quadratic model (Eq. 6); when failed runs leave it inestimable, the largest
        smaller model the remaining runs support (2FI, then linear), with the reason recorded."""
        from demcal.doe import fit_response_surface

        labels = [f.label for f in box]
        full = "quadratic polynomial in coded units (the paper's Eq. 6)"
        try:
            return fit_response_surface(coded, response, labels, model="quadratic", factors=box), "quadratic", full
        except DemcalError as exc:
            if failed == 0:
                raise
            first_error = str(exc)
        for model in ("2fi", "linear"):
            try:
                surface = fit_response_surface(coded, response, labels, model=model, factors=box)
            except DemcalError:
                continue
            self.core.log(f"response surface: the quadratic model is not estimable from the runs left ({first_error}); "
                          f"fitted the {model} model instead")
            return surface, model, (f"{failed} failed run(s) left the quadratic model inestimable ({first_error}); "
                                    f"the {model} model is the largest the remaining runs support")
        raise StudyStopped(f"box_behnken: {failed} run(s) failed and the {len(response)} left cannot fit even a "
                           f"linear model ({first_error}); see `demcal study status` for the failures, fix the "
                           "rig and run the same command again (finished runs are kept)")

    # --- the optimum (Eq. 7) ---------------------------------------------------------------------------

    def _optimum(self, surface, box) -> tuple[dict[str, float], float]:
        from demcal.doe import optimize_to_target

        core = self.core
        target = core.target
        observed = (float(np.min(surface.response)), float(np.max(surface.response)))
        # desirability limits: the observed responses, widened to reach the target if they miss it
        opt = optimize_to_target(surface, target, box, lower=min(observed[0], target),
                                 upper=max(observed[1], target), seed=self.cfg.study.seed)
        actual = _as_dict(opt.actual, [f.name for f in box])
        actual = {k: float(f"{v:.6g}") for k, v in actual.items()}
        coded = _as_dict(opt.coded, [f.label for f in box])
        interval = [float(x) for x in np.ravel(opt.prediction_interval)] if opt.prediction_interval is not None else None
        predicted = float(np.ravel(opt.predicted)[0]) if np.ndim(opt.predicted) else float(opt.predicted)
        summary = {"target_deg": target, "actual": actual, "coded": coded, "predicted_deg": predicted,
                   "prediction_interval_deg": interval, "bounds": {f.name: [f.low, f.high] for f in box},
                   "details": jsonable(opt.to_dict()), "reachable": bool(opt.reachable)}
        decisions = []
        if not observed[0] <= target <= observed[1]:
            decisions.append(Decision("desirability limits", [min(observed[0], target), max(observed[1], target)],
                                      f"the target {target:g} deg lies outside the observed responses "
                                      f"{observed[0]:.4g}..{observed[1]:.4g} deg; widened the limits to reach it"))
        reason = (f"settings inside the box whose predicted angle equals the target {target:g} deg (Eq. 7), "
                  f"ranked by desirability; {opt.description}".rstrip("; "))
        if not summary["reachable"]:
            reason = (f"no setting inside the box predicts {target:g} deg; took the closest "
                      f"(predicted {predicted:.4g} deg) -- consider other ranges")
        decisions.append(Decision("optimum", actual, reason))
        core.save_stage("optimum", summary, decisions)
        core.log(f"optimum: {', '.join(f'{k} = {v:.4g}' for k, v in actual.items())} (predicted {predicted:.3f} deg)")
        return actual, predicted


def surface_adequacy(surface, center_points: int, target: float, alpha: float = 0.05) -> Decision:
    """Would the paper use this surface? Its model must be significant (p < alpha) and its lack
    of fit not (p >= alpha); otherwise say so, with the seed sd the centre points show and what
    would help."""
    anova = {r.source: r for r in surface.anova}
    model_p = float(surface.model_p)
    lof = anova.get("Lack of fit")
    lof_p = float(lof.p) if lof is not None and lof.p is not None and math.isfinite(lof.p) else None
    pure = anova.get("Pure error")
    seed_sd = math.sqrt(pure.mean_sq) if pure is not None and pure.df > 0 and math.isfinite(pure.mean_sq) else None
    problems, helps = [], []
    if not model_p < alpha:
        problems.append(f"the {surface.model} model is not significant (p = {model_p:.3g} >= {alpha}, R2 "
                        f"{surface.r2:.2f}): its terms explain no more than the seed noise, so its optimum is "
                        "mostly noise")
        spread = f"the centre points' seed sd is {seed_sd:.2f} deg" if seed_sd is not None else "the seed noise is unknown"
        helps.append(f"{spread}: average replicates (study.replicates_per_point = 3 or more divides the noise sd "
                     "by sqrt(3)), widen the factor ranges so the effects outgrow the noise, use a quieter rig "
                     "preset, or the surrogate strategy ([strategy] name = \"surrogate\"), which pools runs and "
                     "replicates where the noise calls for it")
    if lof_p is not None and lof_p < alpha:
        problems.append(f"the lack of fit is significant (p = {lof_p:.3g} < {alpha}): the {surface.model} "
                        "polynomial misses the shape of the response inside the box")
        helps.append("a smaller box around the optimum (steepest_ascent.step_sizes or box_behnken.levels), "
                     "or the surrogate strategy (a Gaussian process has no fixed polynomial shape)")
    value = {"adequate": not problems, "model_p": model_p, "lack_of_fit_p": lof_p, "seed_sd_deg": seed_sd,
             "r2": float(surface.r2)}
    if not problems:
        lof_text = f", lack of fit p = {lof_p:.3g} >= {alpha}" if lof_p is not None else ", no lack-of-fit test"
        return Decision("surface adequacy", value, f"the {surface.model} model is significant (p = {model_p:.3g} "
                        f"< {alpha}){lof_text}: the paper's conditions for using it to place the optimum hold")
    return Decision("surface adequacy", value, "WARNING: " + "; ".join(problems) + ". What would help: "
                    + "; ".join(helps) + f". The optimum for {target:g} deg below is reported all the same.")


def _as_dict(value: Any, names: list[str]) -> dict[str, float]:
    if isinstance(value, dict):
        return {k: float(v) for k, v in value.items()}
    array = np.ravel(np.asarray(value, dtype=float))
    return {name: float(array[j]) for j, name in enumerate(names)}


def _interacting_pairs(surface, alpha: float = 0.05) -> list[list[str]]:
    """Factor pairs whose interaction term is significant (the paper's Figure 10); if none is,
    the pair with the smallest interaction p, so the report always shows one surface."""
    rows = [r for r in surface.anova if "*" in r.source]
    pairs = [r.source.split("*") for r in sorted(rows, key=lambda r: r.p) if r.p < alpha]
    if not pairs and rows:
        pairs = [min(rows, key=lambda r: r.p if np.isfinite(r.p) else 1.0).source.split("*")]
    return pairs
