"""Whole-surface repose angle: the pile's top-view height map read in wedges about a fitted cone axis.

The sector envelopes (`demcal.measure.repose`) read the pile along rays, each from a slab a few
particles wide; on a pile of a hundred coarse leaves each ray sees a handful of leaf edges and
most of the surface is never looked at. Here every surface cell of the pile enters:

1. the height map (highest sphere surface over each cell) is closed (grey-scale closing with a
   disc of ``closing_radius``, default one particle diameter): holes between particles are
   bridged the way a protractor laid on the pile bridges them; closing keeps ridges and slopes;
2. the **axis**: a truncated cone h = min(a - t rho, h_top), rho the horizontal distance from a
   free axis (x_c, y_c), fitted (robust soft-L1 least squares, every azimuth weighted alike) to
   the cells above the toe height; it finds the apex of a pointed pile and the centre of a
   flat-topped one, from the flanks rather than from the top;
3. the **wedges**: the surface is cut into ``n_wedges`` equal wedges about that axis, which tile
   the whole pile; in each, the median closed-surface height per distance bin is the wedge's
   profile (every cell of the wedge counts, the median resists leaf edges and holes);
4. each profile is fitted like a sector envelope (slope band between the toe and the top,
   segmented toe/top trim, Theil-Sen line; `demcal.measure.fitting`), and a poor flank is
   rejected with its reason (`flank_rejection`); the angle is the mean over accepted wedges.

Why wedges and not the single cone's slope t: on a pile whose slope varies with azimuth the
steep flanks lie at small rho and the gentle ones at large rho, so one line through all cells
is flatter than either (an elliptic 30/35 deg cone fits to 30.2 deg); the wedge mean weighs
each azimuth alike and reads 32.5 deg. The single cone's angle is kept as a diagnostic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ConeAxis:
    """The truncated cone fitted to the surface above the toe: axis, slope, flat top."""

    x_m: float
    y_m: float
    apex_height_m: float        # a: the (virtual) apex height above the plate
    slope: float                # t0 = -dh/drho of the cone, averaged round the pile
    plateau_height_m: float     # h_top: where the cone is cut flat (the apex if pointed)
    n_cells: int                # cells above the toe height that were fitted

    @property
    def angle_deg(self) -> float:
        # single-cone angle: theta = atan(t)
        return math.degrees(math.atan(self.slope))

    def to_dict(self) -> dict:
        return {"axis_xy_m": [self.x_m, self.y_m], "apex_height_m": self.apex_height_m,
                "single_cone_angle_deg": self.angle_deg, "plateau_height_m": self.plateau_height_m,
                "n_cells": self.n_cells}


def cell_centres(shape: tuple[int, int], extent: tuple[float, float, float, float]) -> tuple[np.ndarray, np.ndarray]:
    """(ny, nx) grids of the x and y of each height-map cell centre."""
    ny, nx = shape
    x0, x1, y0, y1 = extent
    xc = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    yc = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    return np.meshgrid(xc, yc)


def closed_surface(heights: np.ndarray, cell: float, closing_radius: float) -> np.ndarray:
    """Grey-scale closing of the height map (NaN = plate = 0) with a disc: bridges holes narrower
    than the disc, keeps slopes and ridges (a closing only fills concavities)."""
    from scipy.ndimage import grey_closing

    k = max(int(math.ceil(closing_radius / cell)), 1)
    ox, oy = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))
    disc = ox**2 + oy**2 <= k * k
    surf = np.nan_to_num(heights, nan=0.0)
    # pad with plate so the closing does not invent surface at the map's edge
    padded = np.pad(surf, k + 1, mode="constant", constant_values=0.0)
    return grey_closing(padded, footprint=disc)[k + 1 : -(k + 1), k + 1 : -(k + 1)]


def coarsened(heights: np.ndarray, extent, max_cells: int) -> tuple[np.ndarray, tuple]:
    """Block maximum of the height map (the highest surface over each block) so that it has at
    most ``max_cells`` cells; the extent grows to whole blocks."""
    ny, nx = heights.shape
    f = max(int(math.ceil(math.sqrt(ny * nx / max_cells))), 1)
    if f == 1:
        return heights, extent
    py, px = (-ny) % f, (-nx) % f
    h = np.pad(np.nan_to_num(heights, nan=-np.inf), ((0, py), (0, px)), constant_values=-np.inf)
    h = h.reshape((ny + py) // f, f, (nx + px) // f, f).max(axis=(1, 3))
    h[~np.isfinite(h)] = np.nan
    x0, x1, y0, y1 = extent
    cell = (x1 - x0) / nx
    return h, (x0, x0 + (nx + px) * cell, y0, y0 + (ny + py) * cell)


def azimuth_sector(dx: np.ndarray, dy: np.ndarray, n: int) -> np.ndarray:
    """Sector index 0..n-1 of each offset, sector k covering azimuths [k, k+1) x 360/n deg from +X."""
    k = np.floor(np.mod(np.arctan2(dy, dx), 2 * math.pi) / (2 * math.pi) * n).astype(int)
    return np.clip(k, 0, n - 1)


def fit_cone_axis(
    surface: np.ndarray,
    extent,
    *,
    toe_height: float,
    pile_height: float,
    diameter: float,
    centre_guess: np.ndarray,
    n_azimuths: int = 24,
    n_harmonics: int = 2,
    max_cells: int = 6000,
) -> ConeAxis | None:
    """Robust truncated-cone fit h = min(a - t(phi) rho, h_top) to the cells above ``toe_height``.

    The flank slope may vary round the pile, t(phi) = t0 + sum_n (c_n cos n phi + s_n sin n phi)
    up to ``n_harmonics`` (1: a lopsided pile, steep on one side; 2: an elliptic one), so the axis
    lands on the apex of such piles instead of being pulled toward their gentle side. Cells are
    weighted 1 / (cells in their azimuth sector about the first guess), so a gentle flank (many
    cells per unit height) does not outweigh a steep one. ``slope`` of the result is t0. None
    when fewer than 20 cells lie above the toe.
    """
    from scipy.optimize import least_squares

    gx, gy = cell_centres(surface.shape, extent)
    above = surface >= toe_height
    if int(above.sum()) < 20:
        return None
    X, Y, H = gx[above], gy[above], surface[above]
    if H.size > max_cells:  # an even subsample: the axis needs no more cells than this
        keep = np.linspace(0, H.size - 1, max_cells).astype(int)
        X, Y, H = X[keep], Y[keep], H[keep]
    x0, x1, y0, y1 = extent
    rho = np.hypot(X - centre_guess[0], Y - centre_guess[1])
    low = H < 0.8 * pile_height
    slope0, a0 = np.polyfit(rho[low], H[low], 1) if low.sum() > 3 else (-1.0, pile_height)
    sector = azimuth_sector(X - centre_guess[0], Y - centre_guess[1], n_azimuths)
    counts = np.bincount(sector, minlength=n_azimuths).astype(float)
    weight = np.sqrt(1.0 / counts[sector])
    orders = np.arange(1, n_harmonics + 1)

    def residual(p):
        dx, dy = X - p[0], Y - p[1]
        r, phi = np.hypot(dx, dy), np.arctan2(dy, dx)
        harm = p[5:].reshape(-1, 2) if n_harmonics else np.zeros((0, 2))
        # flank slope round the pile: t(phi) = t0 + sum c_n cos(n phi) + s_n sin(n phi)
        t = p[3] + sum(c * np.cos(n * phi) + s * np.sin(n * phi) for n, (c, s) in zip(orders, harm))
        # truncated cone: flank a - t rho, cut flat at h_top
        return weight * (np.minimum(p[2] - t * r, p[4]) - H)

    t0 = min(max(-slope0, 0.05), 10.0)
    lo = np.r_[x0, y0, toe_height, 1e-3, toe_height, np.full(2 * n_harmonics, -10.0)]
    hi = np.r_[x1, y1, 50.0 * pile_height + 1.0, 20.0, pile_height + diameter, np.full(2 * n_harmonics, 10.0)]
    p0 = np.r_[centre_guess[0], centre_guess[1], a0, t0, min(float(np.percentile(H, 95)), pile_height),
               np.zeros(2 * n_harmonics)]
    p0 = np.clip(p0, lo + 1e-9 * (hi - lo), hi - 1e-9 * (hi - lo))
    # soft-L1 loss: residuals beyond half a particle diameter count linearly (leaf edges, holes)
    fit = least_squares(residual, p0, bounds=(lo, hi), loss="soft_l1", f_scale=0.5 * diameter, tr_solver="lsmr",
                        x_scale="jac", max_nfev=300)
    cx, cy, a, t, hp = (float(v) for v in fit.x[:5])
    return ConeAxis(cx, cy, a, t, hp, int(above.sum()))


def wedge_profile(
    surface: np.ndarray,
    extent,
    axis_xy: np.ndarray,
    azimuth_lo_deg: float,
    azimuth_hi_deg: float,
    bin_width: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Median surface height per distance bin over the pile cells of one wedge about the axis.

    Returns bin centres (distance from the axis, m) and heights (NaN: no pile cell in the bin).
    """
    gx, gy = cell_centres(surface.shape, extent)
    dx, dy = gx - axis_xy[0], gy - axis_xy[1]
    az = np.degrees(np.mod(np.arctan2(dy, dx), 2 * math.pi))
    sel = (surface > 0) & (az >= azimuth_lo_deg) & (az < azimuth_hi_deg)
    rho, h = np.hypot(dx[sel], dy[sel]), surface[sel]
    if rho.size == 0:
        return np.zeros(0), np.zeros(0)
    n_bins = int(math.ceil(float(rho.max()) / bin_width)) + 1
    idx = np.floor(rho / bin_width).astype(int)
    order = np.argsort(idx, kind="stable")
    idx, h = idx[order], h[order]
    profile = np.full(n_bins, np.nan)
    starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
    ends = np.r_[starts[1:], idx.size]
    for s, e in zip(starts, ends):
        profile[idx[s]] = np.median(h[s:e])
    return (np.arange(n_bins) + 0.5) * bin_width, profile


def level_profile(surface: np.ndarray, cell: float, bin_width: float) -> tuple[np.ndarray, np.ndarray]:
    """The pile's equal-area profile: height h against the radius rho of the circle whose area equals
    the area of the surface above h (its level set).

    For a round cone of angle theta, A(h) = pi ((h0 - h) / tan theta)^2, so h(rho) = h0 - rho tan theta
    exactly; for any pile it is the cone with the same area at every height. It needs no centre:
    the k-th highest cell of the map has k cells (area k cell^2) at or above it, so
    rho_k = cell sqrt(k / pi). Returned on bins of ``bin_width`` (bin centres, heights; the height
    of the highest cell whose equal-area radius reaches the bin centre).
    """
    h = np.sort(surface[surface > 0].ravel())[::-1]
    if h.size == 0:
        return np.zeros(0), np.zeros(0)
    # equal-area radius of the k highest cells: pi rho^2 = k cell^2
    n_bins = int(math.ceil(cell * math.sqrt(h.size / math.pi) / bin_width))
    centres = (np.arange(n_bins) + 0.5) * bin_width
    k = np.clip(np.ceil(math.pi * (centres / cell) ** 2).astype(int) - 1, 0, h.size - 1)
    return centres, h[k]
