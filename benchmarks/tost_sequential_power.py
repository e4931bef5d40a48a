#!/usr/bin/env python
"""How well the surrogate's stop rule predicts the verification (issue 10): the chance that the
sequential TOST passes, by Monte Carlo, beside `tost_pass_probability` (normal approximation,
the sd taken as known, all runs at once) that the outlook S uses.

The simulated verification follows `run_verification`'s rule: `first` runs; while the 90 % CI
straddles a margin edge, as many more as `equivalence_runs_needed` says at the observed sd and
mean (80 % power), at least one batch, at most doubling, up to `most`; it stops early once the
CI lies wholly outside the margin. Prints JSON.

    python benchmarks/tost_sequential_power.py [--draws 4000]
"""

from __future__ import annotations

import argparse
import json
import math

import numpy as np
from scipy import stats

from demcal.doe import equivalence_runs_needed
from demcal.study.strategies.surrogate import tost_pass_probability

CASES = [(5.0, 4.0, 22), (5.0, 4.0, 30), (5.0, 4.0, 40), (2.0, 2.0, 20), (0.25, 0.5, 10)]  # (sd, margin, most)
BIASES = (0.0, 0.5, 1.0, 1.5, 2.0)


def sequential_pass(bias: float, sd: float, margin: float, first: int, most: int, batch: int, alpha: float,
                    rng: np.random.Generator, draws: int) -> tuple[float, float]:
    passed, runs = 0, 0
    t = {n: float(stats.t.ppf(1 - alpha, n - 1)) for n in range(2, most + 1)}
    for _ in range(draws):
        x = rng.normal(bias, sd, most)
        n = first
        while True:
            mean, s = float(np.mean(x[:n])), float(np.std(x[:n], ddof=1))
            half = t[n] * s / math.sqrt(n)  # the (1 - 2 alpha) CI of the mean
            if -margin < mean - half and mean + half < margin:
                passed += 1
                break
            if mean + half < -margin or mean - half > margin or n >= most:
                break
            needed = equivalence_runs_needed(s, margin, bias=mean, alpha=alpha)
            step = int(math.ceil(max(batch, min(needed - n, n)) / batch) * batch)
            n = min(most, n + step)
        runs += n
    return passed / draws, runs / draws


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--draws", type=int, default=4000)
    ap.add_argument("--seed", type=int, default=1)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    rows = []
    for sd, margin, most in CASES:
        for bias in BIASES:
            p, n = sequential_pass(bias, sd, margin, 5, most, 2, 0.05, rng, a.draws)
            approx = float(tost_pass_probability(np.array([bias]), most, sd, margin, 0.05)[0])
            rows.append({"noise_sd_deg": sd, "margin_deg": margin, "max_runs": most, "bias_deg": bias,
                         "sequential_pass": round(p, 3), "mean_runs": round(n, 1), "approximation": round(approx, 3)})
    print(json.dumps({"benchmark": "tost_sequential_power", "draws": a.draws, "first": 5, "batch": 2, "alpha": 0.05,
                      "rows": rows}, indent=1))


if __name__ == "__main__":
    main()
