"""The Plackett-Burman screening stage (section 3.1 of the seed paper), shared by the strategies:
which factors matter, with their effects; the others sit at their middle level from then on."""

from __future__ import annotations

import numpy as np

from demcal.study.core import StudyCore, StudyStopped
from demcal.study.records import DesignPoint, ScreeningRecord
from demcal.study.stages import Decision, FactorEffect, select_significant


def run_screening(core: StudyCore) -> ScreeningRecord:
    from demcal.doe import Factor, analyze_screening, plackett_burman

    cfg = core.cfg
    factors = {f.name: Factor(f.name, f.low, f.high, cfg.factor_code(f.name)) for f in cfg.factors}
    design = plackett_burman(list(factors.values()), n_runs=cfg.screening.runs)
    points = [DesignPoint(i + 1, {name: float(design.actual[i, j]) for j, name in enumerate(factors)},
                          cfg.study.replicates_per_point) for i in range(design.n_runs)]
    results = core.evaluate("screening", points)
    missing = [r.point for r in results if not r.finished]
    extra: list[Decision] = []
    if not missing:
        screening = analyze_screening(design, np.array([r.mean for r in results]))
    else:
        # on_failure = 'continue': a main-effects least-squares fit on the runs that have a result
        used = [i for i, r in enumerate(results) if r.finished]
        if len(used) < len(factors) + 2:
            raise StudyStopped(f"only {len(used)} of {len(points)} screening runs have a result; the screening needs "
                               f"at least {len(factors) + 2}; fix the failures and run the same command again",
                               field="stage.screening")
        screening = analyze_screening(np.asarray(design.coded)[used], np.array([results[i].mean for i in used]),
                                      factor_names=[f.label for f in factors.values()])
        extra.append(Decision("runs used in the screening", len(used),
                              f"points {missing} failed; main effects fitted on the other {len(used)} runs "
                              "(no longer an orthogonal design: effects may be correlated)"))
    label_to_name = {factors[name].label: name for name in factors}
    effects = [FactorEffect(label_to_name[r.factor], r.effect, r.contribution_pct, r.p) for r in screening.rows]
    sc = cfg.screening
    significant, decision = select_significant(
        effects, selection=sc.selection, alpha=sc.alpha, top_k=sc.top_k, max_significant=sc.max_significant,
        fallback_top_k=sc.fallback_top_k, override=sc.significant, min_significant=sc.min_significant)
    significant = [n for n in cfg.factor_names if n in significant]  # table order; the ranking is in the reason
    core.log(f"screening: significant {', '.join(significant)} -- {decision.reason}")
    coded = {i + 1: {n: float(design.coded[i, j]) for j, n in enumerate(factors)} for i in range(design.n_runs)}
    coded_labels = {p: {factors[n].label: c for n, c in row.items()} for p, row in coded.items()}
    decisions = (*extra, decision)
    core.save_stage("screening", {
        "design": "plackett_burman", "n_runs": design.n_runs,
        "factors": {n: {"code": f.label, "low": f.low, "high": f.high} for n, f in factors.items()},
        "runs": [r.row(coded=coded_labels[r.point]) for r in results],
        "analysis": {**screening.to_dict(), "label_to_name": label_to_name},
        "significant": significant}, decisions)
    by_name = {e.name: e.effect for e in effects}
    fixed = {k: v for k, v in cfg.middle_levels().items() if k not in significant}
    return ScreeningRecord(tuple(significant), by_name, {k: 0.5 * v for k, v in by_name.items()}, fixed,
                           tuple(results), coded, decisions)
