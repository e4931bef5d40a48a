"""matplotlib figures of a study report (PNG, Agg backend, no display needed)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np


def _plt():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def pareto_chart(rows: list[dict[str, Any]], alpha: float, path: Path) -> Path:
    """Pareto chart of the screening: contribution % per factor, largest first, cumulative line;
    bars of factors with p < alpha are dark."""
    plt = _plt()
    ordered = sorted(rows, key=lambda r: -r["contribution_pct"])
    labels = [r["factor"] for r in ordered]
    values = np.array([r["contribution_pct"] for r in ordered])
    colours = ["#1f4e79" if r["p"] < alpha else "#9dc3e6" for r in ordered]
    fig, ax = plt.subplots(figsize=(6.4, 3.6), dpi=110)
    ax.bar(labels, values, color=colours)
    for i, r in enumerate(ordered):
        sign = "+" if r["effect"] >= 0 else "-"
        ax.text(i, values[i], f"{sign}{abs(r['effect']):.2f}", ha="center", va="bottom", fontsize=8)
    ax2 = ax.twinx()
    ax2.plot(labels, np.cumsum(values), color="#c00000", marker="o", lw=1.2)
    ax2.set_ylim(0, 105)
    ax2.set_ylabel("cumulative %")
    ax.set_ylabel("contribution %")
    ax.set_title(f"Plackett-Burman screening (dark: p < {alpha}; labels: effect, deg)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def ascent_chart(steps: list[int], angles: list[float | None], target: float, best: int | None, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.0, 3.4), dpi=110)
    xs = [s for s, a in zip(steps, angles) if a is not None]
    ys = [a for a in angles if a is not None]
    ax.plot(xs, ys, "o-", color="#1f4e79", label="simulated angle")
    ax.axhline(target, color="#c00000", ls="--", label=f"target {target:g} deg")
    if best is not None and best in xs:
        ax.plot([best], [ys[xs.index(best)]], "s", ms=11, mfc="none", mec="#c00000", label=f"least error (step {best})")
    ax.set_xlabel("steepest-ascent step")
    ax.set_ylabel("repose angle (deg)")
    ax.set_xticks(xs)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def evaluate_polynomial(coefficients: dict[str, float], coded: dict[str, np.ndarray]) -> np.ndarray:
    """Evaluate a coded polynomial given as term -> coefficient ('Intercept', 'X2', 'X2*X3', 'X2^2')."""
    shape = np.broadcast(*coded.values()).shape if coded else ()
    total = np.zeros(shape)
    for term, b in coefficients.items():
        if term == "Intercept":
            total = total + b
            continue
        value = np.ones(shape)
        for factor in term.split("*"):
            name, _, power = factor.partition("^")
            value = value * np.asarray(coded[name]) ** (int(power) if power else 1)
        total = total + b * value
    return total


def surface_plot(coefficients: dict[str, float], pair: tuple[str, str], bounds: dict[str, tuple[float, float]],
                 labels: list[str], held: dict[str, float], points: list[dict[str, float]] | None, path: Path,
                 names: dict[str, str] | None = None) -> Path:
    """Response surface of one factor pair (actual units on the axes), the others held at `held`
    (coded), as the paper's Figure 10; `points` are runs on that slice (red dots)."""
    plt = _plt()
    a, b = pair
    grid = np.linspace(-1, 1, 41)
    ca, cb = np.meshgrid(grid, grid)
    coded = {lab: np.full_like(ca, held.get(lab, 0.0)) for lab in labels}
    coded[a], coded[b] = ca, cb
    z = evaluate_polynomial(coefficients, coded)

    def actual(label: str, c: np.ndarray) -> np.ndarray:
        low, high = bounds[label]
        return 0.5 * (low + high) + c * 0.5 * (high - low)

    fig = plt.figure(figsize=(5.4, 4.2), dpi=110)
    ax = fig.add_subplot(111, projection="3d")
    ax.plot_surface(actual(a, ca), actual(b, cb), z, cmap="viridis", linewidth=0, antialiased=True, alpha=0.9)
    if points:
        ax.scatter([p[a] for p in points], [p[b] for p in points], [p["angle_deg"] for p in points], color="#c00000", s=12)
    names = names or {}
    ax.set_xlabel(f"{a} {names.get(a, '')}".strip(), fontsize=8)
    ax.set_ylabel(f"{b} {names.get(b, '')}".strip(), fontsize=8)
    ax.set_zlabel("repose angle (deg)", fontsize=8)
    held_text = ", ".join(f"{k} = {v:+.2g}" for k, v in held.items() if k not in pair)
    ax.set_title(f"{a} x {b}" + (f" ({held_text} coded)" if held_text else ""), fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def verification_chart(values: list[float], target: float, mean: float, path: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(5.6, 3.2), dpi=110)
    runs = np.arange(1, len(values) + 1)
    ax.plot(runs, values, "o", color="#1f4e79", label="verification runs")
    ax.axhline(target, color="#c00000", ls="--", label=f"physical {target:g} deg")
    ax.axhline(mean, color="#1f4e79", ls=":", label=f"mean {mean:.2f} deg")
    ax.set_xticks(runs)
    ax.set_xlabel("run")
    ax.set_ylabel("repose angle (deg)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


KIND_COLOURS = {"candidate": "#1f4e79", "replicate": "#c55a11", "variance": "#2e7d32", "probe": "#7b1fa2",
                "noise check": "#b8860b"}


def sequence_chart(initial: list[float], sequence: list[dict[str, Any]], iterations: list[dict[str, Any]],
                   target: float, margin: float, path: Path) -> Path:
    """The surrogate's run sequence: every run's angle in run order (the initial design grey, then
    each batch's points by why they were chosen, with the angle the model predicted there), the
    target and the placement margin; below, the stop rule's probability after each batch."""
    plt = _plt()
    fig, (ax, bx) = plt.subplots(2, 1, figsize=(7.2, 5.4), dpi=110, sharex=True,
                                 gridspec_kw={"height_ratios": [2.2, 1]})
    n0 = len(initial)
    ax.plot(np.arange(1, n0 + 1), initial, "o", color="#999999", ms=4, label="initial design")
    x = n0
    for kind, colour in KIND_COLOURS.items():
        xs, ys, pm, ps = [], [], [], []
        position = n0
        for row in sequence:
            for angle in row["angles_deg"]:
                position += 1
                if row["kind"] == kind:
                    xs.append(position)
                    ys.append(angle)
                    pm.append(row["predicted_deg"])
                    ps.append(row["predicted_sd_deg"])
        if xs:
            ax.errorbar(xs, pm, yerr=1.96 * np.asarray(ps), fmt="none", ecolor=colour, alpha=0.35, lw=3)
            ax.plot(xs, ys, "o", color=colour, ms=5, label=kind)
        x = max(x, position)
    ax.axhline(target, color="#c00000", ls="--", lw=1, label=f"target {target:g} deg")
    ax.axhspan(target - margin, target + margin, color="#c00000", alpha=0.08, label=f"+-{margin:g} deg")
    ax.set_ylabel("repose angle (deg)")
    ax.legend(fontsize=7, ncol=3, loc="best")
    ax.set_title("Run sequence (bars: the model's 95 % band where the run was planned)", fontsize=9)
    runs = [it["runs_used"] for it in iterations]
    bx.plot(runs, [it["probability"] for it in iterations], "s-", color="#1f4e79", ms=4)
    bx.axhline(0.95, color="#c00000", ls=":", lw=1)
    bx.set_ylim(0, 1.02)
    bx.set_xlabel("runs so far")
    bx.set_ylabel("P(within margin)")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def gp_map(grid: dict[str, Any], target: float, calibrated: dict[str, float], runs: list[dict[str, float]],
           path: Path, names: dict[str, str] | None = None) -> Path:
    """The GP's mean (with the target contour) and sd over one pair of searched factors, the others at
    the calibrated set; the calibrated point (star) and the runs on that slice (dots)."""
    plt = _plt()
    names = names or {}
    fig, axes = plt.subplots(1, 2, figsize=(9.0, 3.8), dpi=110)
    if len(grid["pair"]) == 1:
        name = grid["pair"][0]
        xs, mean, sd = np.asarray(grid["axes"][0]), np.asarray(grid["mean"]), np.asarray(grid["sd"])
        axes[0].plot(xs, mean, color="#1f4e79")
        axes[0].fill_between(xs, mean - 1.96 * sd, mean + 1.96 * sd, color="#1f4e79", alpha=0.2)
        axes[0].axhline(target, color="#c00000", ls="--")
        axes[0].plot([calibrated[name]], [target], "*", ms=14, color="#c00000")
        axes[0].set_xlabel(names.get(name, name), fontsize=8)
        axes[0].set_ylabel("repose angle (deg)")
        axes[1].plot(xs, sd, color="#1f4e79")
        axes[1].set_xlabel(names.get(name, name), fontsize=8)
        axes[1].set_ylabel("posterior sd (deg)")
    else:
        a, b = grid["pair"]
        xa, xb = np.asarray(grid["axes"][0]), np.asarray(grid["axes"][1])
        for ax, field, title, cmap in ((axes[0], "mean", "GP mean (deg)", "viridis"),
                                       (axes[1], "sd", "GP posterior sd (deg)", "magma")):
            z = np.asarray(grid[field])
            filled = ax.contourf(xa, xb, z, levels=14, cmap=cmap)
            fig.colorbar(filled, ax=ax, shrink=0.9)
            mean = np.asarray(grid["mean"])
            if mean.min() <= target <= mean.max():
                ax.contour(xa, xb, mean, levels=[target], colors="white" if field == "mean" else "#00c0ff",
                           linewidths=2)
            if runs:
                ax.plot([r[a] for r in runs], [r[b] for r in runs], "o", ms=4, mfc="none", mec="white"
                        if field == "mean" else "#00c0ff")
            ax.plot([calibrated[a]], [calibrated[b]], "*", ms=15, color="#c00000", mec="white")
            ax.set_xlabel(names.get(a, a), fontsize=8)
            ax.set_ylabel(names.get(b, b), fontsize=8)
            ax.set_title(title, fontsize=9)
    fig.suptitle(f"target contour {target:g} deg (line), calibrated set (star), runs on the slice (circles)", fontsize=9)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


def verification_ci_chart(values: list[float], target: float, margin: float, mean: float, ci95: list[float],
                          ci_tost: list[float], path: Path) -> Path:
    """Verification runs with their mean, its 95 % CI and the TOST's (1 - 2 alpha) CI against the
    target and its equivalence margin."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(6.4, 3.4), dpi=110)
    runs = np.arange(1, len(values) + 1)
    ax.axhspan(target - margin, target + margin, color="#2e7d32", alpha=0.10, label=f"target +-{margin:g} deg")
    ax.axhline(target, color="#c00000", ls="--", lw=1, label=f"physical {target:g} deg")
    ax.plot(runs, values, "o", color="#1f4e79", ms=4, label="verification runs")
    right = len(values) + 1.5
    ax.errorbar([right], [mean], yerr=[[mean - ci95[0]], [ci95[1] - mean]], fmt="s", color="#1f4e79", capsize=5,
                label="mean, 95 % CI")
    ax.errorbar([right + 0.8], [mean], yerr=[[mean - ci_tost[0]], [ci_tost[1] - mean]], fmt="D", color="#c55a11",
                capsize=5, label="TOST CI")
    ax.set_xlabel("run")
    ax.set_ylabel("repose angle (deg)")
    ax.legend(fontsize=7, loc="best")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path


# ------------------------------------------------------------ Design-Expert's diagnostics of the fit
def diagnostics_charts(actual: list[float], predicted: list[float], runs: list[int], fig_dir: Path) -> dict[str, Path]:
    """The three residual diagnostics Design-Expert shows beside the ANOVA, one PNG each:
    residuals vs predicted, predicted vs actual (with the 1:1 line) and the normal probability
    plot of the residuals (ordered residuals against normal quantiles, Filliben's plotting positions)."""
    from scipy import stats

    plt = _plt()
    y, yhat = np.asarray(actual, float), np.asarray(predicted, float)
    resid = y - yhat  # residual e_i = y_i - y_hat_i
    out: dict[str, Path] = {}

    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=110)
    ax.scatter(yhat, resid, color="#1f4e79", s=18)
    for r, x, e in zip(runs, yhat, resid):
        ax.annotate(str(r), (x, e), fontsize=6, xytext=(2, 2), textcoords="offset points")
    ax.axhline(0.0, color="#c00000", lw=1)
    ax.set_xlabel("predicted repose angle (deg)")
    ax.set_ylabel("residual (deg)")
    ax.set_title("Residuals vs predicted", fontsize=9)
    fig.tight_layout()
    out["residuals_vs_predicted"] = fig_dir / "diagnostic-residuals-vs-predicted.png"
    fig.savefig(out["residuals_vs_predicted"])
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=110)
    ax.scatter(y, yhat, color="#1f4e79", s=18)
    lims = [min(y.min(), yhat.min()), max(y.max(), yhat.max())]
    ax.plot(lims, lims, color="#c00000", lw=1, label="predicted = actual")
    ax.set_xlabel("actual repose angle (deg)")
    ax.set_ylabel("predicted repose angle (deg)")
    ax.set_title("Predicted vs actual", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out["predicted_vs_actual"] = fig_dir / "diagnostic-predicted-vs-actual.png"
    fig.savefig(out["predicted_vs_actual"])
    plt.close(fig)

    (quantiles, ordered), (slope, intercept, r) = stats.probplot(resid, dist="norm")
    fig, ax = plt.subplots(figsize=(4.6, 3.6), dpi=110)
    ax.scatter(ordered, quantiles, color="#1f4e79", s=18)
    line = np.array([quantiles.min(), quantiles.max()])
    ax.plot(slope * line + intercept, line, color="#c00000", lw=1, label=f"normal line (r = {r:.3f})")
    ax.set_xlabel("residual (deg)")
    ax.set_ylabel("normal quantile")
    ax.set_title("Normal probability plot of the residuals", fontsize=9)
    ax.legend(fontsize=7)
    fig.tight_layout()
    out["normal_plot"] = fig_dir / "diagnostic-normal-plot.png"
    fig.savefig(out["normal_plot"])
    plt.close(fig)
    return out


def contour_plot(coefficients: dict[str, float], pair: tuple[str, str], bounds: dict[str, tuple[float, float]],
                 labels: list[str], held: dict[str, float], target: float, optimum: dict[str, float] | None,
                 path: Path, names: dict[str, str] | None = None) -> Path:
    """Contours of the fitted surface over one factor pair (actual units), the other factors held at
    `held` (coded; the optimum's levels), the target angle's contour drawn bold and the optimum (coded
    levels in `optimum`) starred, as Design-Expert's contour view."""
    plt = _plt()
    a, b = pair
    grid = np.linspace(-1, 1, 81)
    ca, cb = np.meshgrid(grid, grid)
    coded = {lab: np.full_like(ca, held.get(lab, 0.0)) for lab in labels}
    coded[a], coded[b] = ca, cb
    z = evaluate_polynomial(coefficients, coded)

    def actual(label: str, c):
        low, high = bounds[label]
        return 0.5 * (low + high) + np.asarray(c) * 0.5 * (high - low)

    fig, ax = plt.subplots(figsize=(4.8, 3.9), dpi=110)
    filled = ax.contourf(actual(a, ca), actual(b, cb), z, levels=12, cmap="viridis")
    fig.colorbar(filled, ax=ax, label="predicted repose angle (deg)")
    ax.contour(actual(a, ca), actual(b, cb), z, levels=12, colors="white", linewidths=0.4)
    if z.min() <= target <= z.max():
        ax.contour(actual(a, ca), actual(b, cb), z, levels=[target], colors="#c00000", linewidths=2.0)
    ax.plot([], [], color="#c00000", lw=2, label=f"target {target:g} deg")
    if optimum is not None:
        ax.plot(actual(a, optimum[a]), actual(b, optimum[b]), "*", color="#ffd700", mec="black", ms=14,
                label="optimum")
    names = names or {}
    ax.set_xlabel(f"{a} {names.get(a, '')}".strip(), fontsize=8)
    ax.set_ylabel(f"{b} {names.get(b, '')}".strip(), fontsize=8)
    held_text = ", ".join(f"{k} = {v:+.2g}" for k, v in held.items() if k not in pair)
    ax.set_title(f"{a} x {b}" + (f" ({held_text} coded)" if held_text else ""), fontsize=9)
    ax.legend(fontsize=7, loc="upper right")
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)
    return path
