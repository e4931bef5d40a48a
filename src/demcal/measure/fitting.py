"""Robust straight-line fits and the slope-band rule shared by pile and photo measurement.

A repose-angle flank is a profile h(s): height above the plate against horizontal
distance s from the pile centre. The flattened top and the toe (run-out skirt) are not
part of the slope, so only a band of heights is fitted:

- walk outward from the highest point of the profile;
- the band starts where the profile's outward hull (the highest point at or beyond each
  distance, which bridges holes between particles) falls below ``top_fraction`` x peak;
- it ends where that hull falls below the toe height ``max(toe_fraction x peak,
  toe_min_height)``, or at a gap of empty bins wider than the allowed gap;
- a concave toe that reaches above that toe height, and a rounded top reaching below
  the top cut, are cut off (`trim_toe`): a segmented regression finds where the lower
  (upper) half of the band flattens, and the band ends (starts) there when the break is
  significant (F test);
- a robust line (Theil-Sen by default, Huber optional) is fitted to the points in the
  band; the angle is atan(|slope|).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from demcal.errors import DemcalError

FIT_METHODS = ("theil-sen", "huber")


@dataclass(frozen=True)
class LineFit:
    """A fitted line h = intercept + slope * s over the points used."""

    slope: float
    intercept: float
    r2: float
    n_points: int


def robust_line_fit(s: np.ndarray, h: np.ndarray, method: str = "theil-sen") -> LineFit:
    """Fit h = a + b s robustly; R^2 is 1 - SS_res / SS_tot of that line on the same points."""
    s = np.asarray(s, dtype=float)
    h = np.asarray(h, dtype=float)
    if method not in FIT_METHODS:
        raise DemcalError(f"unknown fit method {method!r}; use one of {FIT_METHODS}", field="fit_method")
    if s.size < 2:
        return LineFit(float("nan"), float("nan"), float("nan"), int(s.size))
    if method == "theil-sen":
        from scipy.stats import theilslopes

        # Theil-Sen estimator: median of pairwise slopes, intercept median(h - b s)
        slope, _intercept, _lo, _hi = theilslopes(h, s)
        intercept = float(np.median(h - slope * s))
    else:
        import statsmodels.api as sm

        # Huber M-estimator (IRLS), statsmodels RLM with HuberT norm
        design = sm.add_constant(s, has_constant="add")
        result = sm.RLM(h, design, M=sm.robust.norms.HuberT()).fit()
        intercept, slope = (float(v) for v in result.params)
    residual = h - (intercept + slope * s)
    ss_tot = float(np.sum((h - h.mean()) ** 2))
    # coefficient of determination of the fitted line
    r2 = 1.0 - float(np.sum(residual**2)) / ss_tot if ss_tot > 0 else float("nan")
    return LineFit(float(slope), float(intercept), r2, int(s.size))


def outward_hull(heights: np.ndarray) -> np.ndarray:
    """Non-increasing upper hull of an outward profile: max of the heights at this point and beyond.

    Empty bins (NaN) and single low bins (holes between particles) take the hull value, so
    the band limits below are not cut short by a hole.
    """
    h = np.where(np.isfinite(heights), heights, -np.inf)
    hull = np.maximum.accumulate(h[::-1])[::-1]
    return np.where(np.isfinite(hull), hull, np.nan)


def slope_band(
    heights: np.ndarray,
    peak_height: float,
    top_fraction: float,
    toe_height: float,
    max_gap: int,
) -> np.ndarray:
    """Boolean mask of profile points (ordered outward) that lie on the slope band.

    ``heights`` are heights above the plate, NaN where a bin is empty. Outward from the
    highest point, the band holds the points where the outward hull (`outward_hull`) is
    below ``top_fraction * peak_height`` and at or above ``toe_height``; the walk stops at
    the toe or after more than ``max_gap`` consecutive empty bins (the pile edge).
    """
    heights = np.asarray(heights, dtype=float)
    mask = np.zeros(heights.shape, dtype=bool)
    finite = np.isfinite(heights)
    if not finite.any():
        return mask
    hull = outward_hull(heights)
    top_height = top_fraction * peak_height
    start = int(np.nanargmax(heights))
    gap = 0
    for i in range(start, heights.size):
        if not finite[i]:
            gap += 1
            if gap > max_gap:
                break
            continue
        gap = 0
        if hull[i] < toe_height:
            break
        if hull[i] < top_height:
            mask[i] = True
    return mask


def _flattening_break(x, y, *, outer: bool, min_points, fit_method, f_critical, min_flattening, hole_sigma):
    """Best significant break where the profile flattens, outward (toe) or inward (top); None if none.

    Segmented least squares h = a + b s + c g(s) with g = max(s - s_b, 0) for a toe (outer
    end) or g = min(s - s_b, 0) for a rounded top (inner end); a break counts only when the
    flatter segment's slope is b + c with c >= ``min_flattening`` x |b| (b < 0), and is
    significant when F = (SSE_line - SSE_seg) / (SSE_seg / (n - 3)) x (1 - rho) / (1 + rho)
    exceeds ``f_critical`` (rho: lag-1 autocorrelation of the segmented residuals).
    """
    line = robust_line_fit(x, y, fit_method)
    residual = y - (line.intercept + line.slope * x)
    # robust scale of the residuals: 1.4826 x median absolute deviation
    scale = 1.4826 * float(np.median(np.abs(residual - np.median(residual))))
    keep = residual >= -hole_sigma * scale if scale > 0 else np.ones(x.size, dtype=bool)
    xk, yk = x[keep], y[keep]
    n = xk.size
    if n < 3 * min_points:
        return None
    ones = np.ones(n)
    sse_line = float(np.sum((yk - np.polyval(np.polyfit(xk, yk, 1), xk)) ** 2))
    # candidate breaks: the lower (toe) or upper (top) half of the band's height range
    hull = outward_hull(yk)
    below_mid = hull < 0.5 * (hull[0] + hull[-1])
    first_low = int(np.argmax(below_mid)) if below_mid.any() else n
    ks = range(max(first_low, min_points), n - min_points) if outer else range(min_points, min(first_low, n - min_points))
    best_sse, best_break, best_res = np.inf, None, None
    for k in ks:
        hinge = np.maximum(xk - xk[k], 0.0) if outer else np.minimum(xk - xk[k], 0.0)
        design = np.column_stack([ones, xk, hinge])
        coef, *_ = np.linalg.lstsq(design, yk, rcond=None)
        flank_slope, flattening = coef[1], coef[2]
        # the flatter segment's slope is b + c in both cases
        if not (flank_slope < 0 and flattening >= min_flattening * -flank_slope):
            continue
        res = yk - design @ coef
        sse = float(np.sum(res**2))
        if sse < best_sse:
            best_sse, best_break, best_res = sse, xk[k], res
    if best_break is None or best_sse <= 0:
        return None
    # lag-1 autocorrelation of the segmented fit's residuals (bumpy outlines are correlated)
    rho = min(max(float(np.sum(best_res[1:] * best_res[:-1]) / best_sse), 0.0), 0.95)
    # F test of the segmented fit (one extra parameter) against the straight line,
    # deflated by (1 - rho) / (1 + rho) for AR(1)-correlated residuals
    f_stat = (sse_line - best_sse) / (best_sse / (n - 3)) * (1.0 - rho) / (1.0 + rho)
    return best_break if f_stat > f_critical else None


def trim_toe(
    s: np.ndarray,
    h: np.ndarray,
    band: np.ndarray,
    *,
    min_points: int,
    fit_method: str = "theil-sen",
    f_critical: float = 15.0,
    min_flattening: float = 0.5,
    hole_sigma: float = 3.0,
    top_min_flattening: float | None = 0.2,
) -> np.ndarray:
    """Cut a concave toe (run-out skirt) off the outer end of a slope band, and a rounded
    top (convex shoulder) off its inner end.

    Segmented ("hockey-stick") least-squares regression h = a + b s + c max(s - s_b, 0)
    (toe) or h = a + b s + c min(s - s_b, 0) (top), the break s_b tried at every band
    point in the lower (toe) or upper (top) half of the band's height range that leaves
    at least ``min_points`` on either side. Only a real flattening counts: c >=
    ``min_flattening`` x |b| (the flatter segment's slope at most half the flank slope by
    default; bumps of a rough surface bend the line far less). The band is cut at the best
    such break when
    F = (SSE_line - SSE_segmented) / (SSE_segmented / (n - 3)) x (1 - rho) / (1 + rho)
    exceeds ``f_critical`` (rho: lag-1 autocorrelation of the segmented fit's residuals, so
    a bumpy outline does not count as many independent points). Holes between particles
    (points more than ``hole_sigma`` robust sd below a robust line through the band) are
    left out of the test. The toe is cut first, then the top is tested on what is left.
    Bands shorter than 3 x ``min_points`` are returned unchanged.
    """
    kw = dict(min_points=min_points, fit_method=fit_method, f_critical=f_critical,
              min_flattening=min_flattening, hole_sigma=hole_sigma)
    band = band.copy()
    idx = np.nonzero(band)[0]
    if idx.size < 3 * min_points:
        return band
    toe_break = _flattening_break(s[idx], h[idx], outer=True, **kw)
    if toe_break is not None:
        band[idx[s[idx] > toe_break]] = False
    idx = np.nonzero(band)[0]
    if top_min_flattening is not None and idx.size >= 3 * min_points:
        kw["min_flattening"] = top_min_flattening
        top_break = _flattening_break(s[idx], h[idx], outer=False, **kw)
        if top_break is not None:
            band[idx[s[idx] < top_break]] = False
    return band


def check_band_rule(top_fraction: float, toe_fraction: float) -> None:
    """Validate the slope-band fractions (user parameters)."""
    if not 0.0 < toe_fraction < top_fraction < 1.0:
        raise DemcalError(
            f"need 0 < toe_fraction < top_fraction < 1, got toe_fraction={toe_fraction}, "
            f"top_fraction={top_fraction}; e.g. top_fraction=0.9, toe_fraction=0.15",
            field="top_fraction/toe_fraction",
        )


def flank_rejection(
    slope: float,
    r2: float,
    n_points: int,
    fit_range: tuple[float, float],
    pile_height: float,
    *,
    min_points: int,
    min_r2: float,
    min_span_fraction: float,
) -> str | None:
    """Why a fitted flank is not a repose slope, or None when it is one.

    A flank is rejected when it has fewer than ``min_points`` points, rises outward, fits its
    line with R^2 below ``min_r2`` (scatter, not a slope), or when the fitted line drops less than
    ``min_span_fraction`` x the pile height over its points (a plateau: a few points on a flat top
    or a ledge read as a slope; a real flank runs from near the top to the toe).
    """
    if n_points < min_points:
        return f"too few points ({n_points} < {min_points})"
    if not slope < 0:
        return "the profile rises outward (no flank)"
    if not r2 >= min_r2:
        return f"poor fit: R^2 {r2:.2f} < {min_r2:g}"
    # height the fitted line drops over the fitted range
    drop = abs(slope) * abs(fit_range[1] - fit_range[0])
    if drop < min_span_fraction * pile_height:
        return (f"plateau: the fitted line drops {drop * 1e3:.1f} mm (< {min_span_fraction:g} x the pile "
                f"height {pile_height * 1e3:.1f} mm)")
    return None
