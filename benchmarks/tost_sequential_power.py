#!/usr/bin/env python
"""The sequential TOST of `run_verification` by Monte Carlo (issue 10): its false-pass rate at
the margin edge and its power, with and without error spending over the looks, beside the stop
rule's `tost_pass_probability` (normal approximation, the sd known, all runs at once).

The looks follow `SequentialPlan.next_size` (the rule `run_verification` uses): `first` runs;
while the CI straddles a margin edge, as many more as `equivalence_runs_needed` says at the
observed sd and mean (80 % power), at least one batch, at most doubling before the last look,
up to `most`; a CI wholly outside the margin stops early. "unspent" is the rule before error
spending (every look at alpha, as many looks as doubling allows); "looks K" tests every look at
Pocock's nominal level for K planned looks. Prints JSON.

    python benchmarks/tost_sequential_power.py [--draws 20000] [--looks 1 2 3 4]
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from demcal.doe.sequential import SequentialPlan, sequential_pass_rate
from demcal.study.strategies.surrogate import tost_pass_probability

CASES = [(5.0, 4.0, 24), (5.0, 4.0, 40), (2.0, 2.0, 20), (2.0, 1.6, 43), (0.25, 0.5, 43)]  # (sd, margin, most)
OFFSETS = (1.0, 0.75, 0.5, 0.25, 0.0)  # the true difference from the target, in margins


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=20000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--looks", type=int, nargs="+", default=[1, 2, 3, 4])
    ap.add_argument("--alpha", type=float, default=0.05)
    a = ap.parse_args()
    rows = []
    for sd, margin, most in CASES:
        plans = {"unspent": SequentialPlan(5, most, 99, a.alpha, (), a.alpha)}
        plans.update({f"looks {k}": SequentialPlan.make(5, most, k, a.alpha) for k in a.looks})
        for name, plan in plans.items():
            for share in OFFSETS:
                bias = share * margin
                p, n = sequential_pass_rate(bias, sd, margin, plan, draws=a.draws, batch=2, seed=a.seed)
                approx = float(tost_pass_probability(np.array([bias]), plan.most if plan.looks > 1 else plan.first,
                                                     sd, margin, plan.nominal_alpha)[0])
                rows.append({"noise_sd_deg": sd, "margin_deg": margin, "max_runs": most, "design": name,
                             "planned_looks": list(plan.sizes), "nominal_alpha": round(plan.nominal_alpha, 5),
                             "offset_deg": bias, "pass_rate": round(p, 4), "mean_runs": round(n, 1),
                             "approximation": round(approx, 3)})
    edge = [r for r in rows if r["offset_deg"] == r["margin_deg"]]
    print(json.dumps({"benchmark": "tost_sequential_power", "draws": a.draws, "first": 5, "batch": 2,
                      "alpha": a.alpha, "false_pass_at_edge": {f"{r['design']} sd {r['noise_sd_deg']:g} "
                                                                f"+-{r['margin_deg']:g} most {r['max_runs']}":
                                                                r["pass_rate"] for r in edge},
                      "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
