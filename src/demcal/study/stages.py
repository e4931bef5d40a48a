"""The decisions between stages, as small pure functions.

Each returns its choice together with a `Decision` (what was decided, why, and whether the
config overrode it), so the store and the report can say why the study went where it went.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

from demcal.doe.designs import ascent_path_value, ascent_start
from demcal.study.config import physical_limits

# The paper strategy's stages (a study stores its own list in meta "stages").
STAGES = ("screening", "steepest_ascent", "box_behnken", "optimum", "verification")


@dataclass(frozen=True)
class Decision:
    what: str
    value: Any
    reason: str
    overridden: bool = False

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


def derive_seed(base_seed: int, stage: str, point: int, replicate: int) -> int:
    """A run's seed from the study seed and its place in the study (stable across resumes)."""
    digest = hashlib.sha256(f"{base_seed}:{stage}:{point}:{replicate}".encode()).digest()
    return int.from_bytes(digest[:4], "little") & 0x7FFFFFFF


def param_hash(params: dict[str, float]) -> str:
    return hashlib.sha256(json.dumps({k: float(v) for k, v in sorted(params.items())}, sort_keys=True).encode()).hexdigest()


def run_identity(context_hash: str, stage: str, point: int, replicate: int, params: dict[str, float], seed: int) -> str:
    """Identity of one run: same simulation context, place, parameters and seed = same run."""
    text = json.dumps([context_hash, stage, point, replicate, param_hash(params), seed])
    return hashlib.sha256(text.encode()).hexdigest()[:32]


# --- screening -> significant factors --------------------------------------------------------------


@dataclass(frozen=True)
class FactorEffect:
    name: str
    effect: float
    contribution_pct: float
    p: float


def select_significant(effects: list[FactorEffect], *, selection: str, alpha: float, top_k: int,
                       max_significant: int | None, fallback_top_k: int,
                       override: list[str] | None, min_significant: int = 1) -> tuple[list[str], Decision]:
    """Significant factors from a screening: p < alpha (ranked by contribution), or the top k.

    No factor below alpha -> the `fallback_top_k` largest contributions, with the reason recorded.
    Fewer than `min_significant` below alpha -> the next largest contributions are added up to it
    (a response-surface design needs 2 factors, a Box-Behnken design 3).
    """
    ranked = sorted(effects, key=lambda e: (-e.contribution_pct, e.name))
    if override:
        chosen = [e.name for e in ranked if e.name in override]
        return chosen, Decision("significant factors", chosen, "set in the config (screening.significant)", True)
    if selection == "top_k":
        chosen = [e.name for e in ranked[:top_k]]
        reason = f"the {len(chosen)} largest contributions (screening.selection = 'top_k', top_k = {top_k})"
        return chosen, Decision("significant factors", chosen, reason)
    chosen = [e.name for e in ranked if e.p < alpha]
    if not chosen:
        # the fallback obeys the same bounds as a selection by p: min_significant <= k <= max_significant
        k = max(fallback_top_k, min_significant)
        k = min(k, max_significant) if max_significant is not None else k
        chosen = [e.name for e in ranked[:k]]
        best_p = min((e.p for e in effects), default=math.nan)
        bounds = "" if k == fallback_top_k else (f", raised to screening.min_significant = {min_significant}"
                                                  if k > fallback_top_k else
                                                  f", lowered to screening.max_significant = {max_significant}")
        reason = (f"no factor had p < {alpha} (smallest p = {best_p:.3g}); fell back to the "
                  f"{len(chosen)} largest contributions (screening.fallback_top_k = {fallback_top_k}{bounds})")
        return chosen, Decision("significant factors", chosen, reason)
    reason = f"p < {alpha}: " + ", ".join(f"{e.name} (p = {e.p:.3g})" for e in ranked if e.p < alpha)
    if len(chosen) < min_significant:
        added = [e for e in ranked if e.name not in chosen][: min_significant - len(chosen)]
        chosen += [e.name for e in added]
        reason += ("; added the next largest contributions " + ", ".join(
            f"{e.name} ({e.contribution_pct:.1f} %, p = {e.p:.3g})" for e in added)
            + f" to reach screening.min_significant = {min_significant} (the response-surface design needs them)")
    if max_significant is not None and len(chosen) > max_significant:
        dropped = chosen[max_significant:]
        chosen = chosen[:max_significant]
        reason += f"; kept the {max_significant} largest contributions (screening.max_significant), dropped {', '.join(dropped)}"
    return chosen, Decision("significant factors", chosen, reason)


# --- steepest ascent ------------------------------------------------------------------------------


@dataclass(frozen=True)
class AscentPlan:
    factors: tuple[str, ...]
    start: dict[str, float]
    step: dict[str, float]  # signed step per factor (actual units)
    fixed: dict[str, float]  # non-significant factors at their middle level
    explicit: dict[str, tuple[float, ...]] = field(default_factory=dict)  # factor -> value per step

    def value(self, name: str, step_number: int) -> float:
        levels = self.explicit.get(name)
        if levels:
            n = len(levels)
            if 1 <= step_number <= n:
                return levels[step_number - 1]
            # beyond an explicit path: continue with the step of its last (first) interval
            if step_number > n:
                return levels[-1] + (step_number - n) * (levels[-1] - levels[-2])
            return levels[0] - (1 - step_number) * (levels[1] - levels[0])
        return ascent_path_value(self.start[name], self.step[name], step_number)

    def point(self, step_number: int) -> dict[str, float]:
        """Parameters of step `step_number` (1 = start; 0, -1, ... or n+1, ... are extensions)."""
        values = {name: self.value(name, step_number) for name in self.factors}
        return {**self.fixed, **{k: _clean(v) for k, v in values.items()}}

    def within_physical_limits(self, step_number: int) -> bool:
        point = self.point(step_number)
        for name in self.factors:
            low, high = physical_limits(name)
            if not low <= point[name] <= high:
                return False
        return True


def _clean(value: float) -> float:
    """Round away binary noise of repeated additions (0.1 + 0.05 ...) at 12 significant digits."""
    return float(f"{value:.12g}")


def plan_ascent(significant: list[str], effects: dict[str, float], ranges: dict[str, tuple[float, float]],
                middles: dict[str, float], n_steps: int, step_sizes: dict[str, float],
                start: dict[str, float], explicit: dict[str, list[float]] | None = None
                ) -> tuple[AscentPlan, list[Decision]]:
    """Move the significant factors along their effect signs; the others sit at their middle.

    Default (the paper's Table 7): each factor crosses its whole range in n_steps - 1 equal steps,
    starting at the end its effect moves away from (low for a positive effect). `explicit`
    gives a factor's value at every step instead (e.g. Table 7's 0.01, 0.05, 0.10, 0.15, 0.20).
    """
    explicit = {k: tuple(float(x) for x in v) for k, v in (explicit or {}).items() if k in significant}
    decisions: list[Decision] = []
    signed: dict[str, float] = {}
    first: dict[str, float] = {}
    for name in significant:
        low, high = ranges[name]
        direction = 1.0 if effects[name] >= 0 else -1.0
        size = step_sizes.get(name, (high - low) / (n_steps - 1))
        signed[name] = direction * size
        first[name] = start.get(name, ascent_start(low, high, direction))
    described = ", ".join(
        f"{n} {list(explicit[n])} (given)" if n in explicit else
        f"{n} {'+' if signed[n] > 0 else '-'}{abs(signed[n]):.4g} from {first[n]:.4g}" for n in significant)
    decisions.append(Decision(
        "steepest-ascent path", {"start": first, "step": signed, "explicit": {k: list(v) for k, v in explicit.items()}},
        f"along the screening effect signs, {n_steps} steps: {described}",
        overridden=bool(step_sizes) or bool(start) or bool(explicit)))
    fixed = {k: v for k, v in middles.items() if k not in significant}
    if fixed:
        decisions.append(Decision("non-significant factors", fixed, "held at the middle of their ranges"))
    return AscentPlan(tuple(significant), first, signed, fixed, explicit), decisions


@dataclass(frozen=True)
class AscentChoice:
    best_step: int | None  # least Eq. 5 error among the steps run
    centre_step: int | None  # centre of the Box-Behnken box
    extend_to: int | None  # a step still to run before choosing (None: choice is final)
    decision: Decision


def choose_ascent_step(errors: dict[int, float], planned: list[int], plan: AscentPlan, *, extend_at_end: bool,
                       max_extra_steps: int, chosen_step: int | None,
                       attempted: list[int] | None = None) -> AscentChoice:
    """Pick the step with the least relative error (Eq. 5); handle a best step at a path end.

    A best step at the end of the path is no centre for a Box-Behnken box (it needs steps n-1
    and n+1): the path is extended one step at a time (up to max_extra_steps, inside physical
    limits), else the box is moved inward so the best step is one of its levels.
    """
    ran = sorted(errors)
    if chosen_step is not None:
        centre = chosen_step
        return AscentChoice(chosen_step, centre, None, Decision(
            "Box-Behnken centre step", centre, "set in the config (steepest_ascent.chosen_step)", True))
    if not ran:
        return AscentChoice(None, None, None, Decision("Box-Behnken centre step", None, "no steepest-ascent run succeeded"))
    best = min(ran, key=lambda j: (errors[j], j))
    attempted = sorted(set(attempted or []) | set(ran))
    extra = [j for j in attempted if j not in planned]
    lowest, highest = ran[0], ran[-1]
    at_end = best in (lowest, highest) and len(ran) >= 2
    if not at_end:
        return AscentChoice(best, best, None, Decision(
            "Box-Behnken centre step", best,
            f"step {best} has the least relative error (Eq. 5: {errors[best]:.3g} %); "
            f"steps {best - 1} and {best + 1} give the low and high levels"))
    outward = best + 1 if best == highest else best - 1
    if (extend_at_end and len(extra) < max_extra_steps and plan.within_physical_limits(outward)
            and outward not in attempted):
        return AscentChoice(best, None, outward, Decision(
            "extend the path", outward,
            f"the least error ({errors[best]:.3g} %) is at the end of the path (step {best}); "
            f"ran step {outward} to look beyond it"))
    why = ("extension is off (steepest_ascent.extend_at_end = false)" if not extend_at_end
           else f"the next step {outward} would leave the physical limits" if not plan.within_physical_limits(outward)
           else f"the extra step {outward} has no result" if outward in attempted
           else f"{len(extra)} extra step(s) used (steepest_ascent.max_extra_steps = {max_extra_steps})")
    centre = best - 1 if best == highest else best + 1
    return AscentChoice(best, centre, None, Decision(
        "Box-Behnken centre step", centre,
        f"the least error ({errors[best]:.3g} %) is at the path end (step {best}) and {why}; "
        f"centred the box on the neighbour step {centre} so steps {centre - 1}..{centre + 1} span it"))


def box_levels(plan: AscentPlan, centre_step: int, overrides: dict[str, tuple[float, float]]) -> tuple[dict[str, tuple[float, float]], Decision]:
    """Low/high of each significant factor: steps n-1 and n+1 of the path (the paper's Table 8)."""
    below, above = plan.point(centre_step - 1), plan.point(centre_step + 1)
    levels = {}
    for name in plan.factors:
        a, b = below[name], above[name]
        levels[name] = (min(a, b), max(a, b))
    overridden = False
    for name, (low, high) in overrides.items():
        if name in levels:
            levels[name] = (float(low), float(high))
            overridden = True
    text = ", ".join(f"{n} {lo:.4g}..{hi:.4g}" for n, (lo, hi) in levels.items())
    reason = (f"steps {centre_step - 1} and {centre_step + 1} of the path as low and high, step {centre_step} as centre: {text}")
    if overridden:
        reason += " (some levels set in box_behnken.levels)"
    return levels, Decision("Box-Behnken levels", {k: list(v) for k, v in levels.items()}, reason, overridden)


def response_design_kind(n_factors: int) -> tuple[str, Decision]:
    if n_factors >= 3:
        return "box_behnken", Decision("response-surface design", "box_behnken",
                                       f"Box-Behnken for {n_factors} significant factors (as the paper)")
    return "central_composite_face", Decision(
        "response-surface design", "central_composite_face",
        f"only {n_factors} significant factor(s): a Box-Behnken design needs 3, so a face-centred "
        "central composite design (three levels, same box) is used")
