"""Repose angle of a pile of spheres, the automatic version of the paper's protractor.

Section 2.6 of the seed paper measures the angle "in both the +X and +Y directions using
the center of the stacked body as the measurement origin, and the results are averaged".
`measure_repose_angle` does this from the final particle positions and radii:

1. strays: particles not linked to the main pile by a chain of near-contacts (gap at most
   ``contact_gap``, default one median diameter), and particles below the plate, are
   ignored; the main pile is the linked group with the largest sphere volume;
2. the top-view height map (highest sphere surface over each grid cell) gives the centre:
   the centroid of the map above half the peak height, weighted by height above that level;
3. for each direction (+X, +Y, -X, -Y and ``n_sectors`` azimuths) the side-view envelope of
   a slab of half-width ``strip_half_width`` along the ray: in each distance bin, the highest
   point of any sphere's silhouette (its circle in the vertical plane of the ray);
4. a robust line over the slope band of that envelope (see `demcal.measure.fitting`);
   angle = atan(|slope|).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from demcal.errors import DemcalError, warn
from demcal.measure.fitting import check_band_rule, flank_rejection, robust_line_fit, slope_band, trim_toe

# Azimuthal sectors of the all-round angle: the one default of the measurement, the rig's [measure]
# n_sectors and `demcal measure repose --sectors` (15 deg apart; issue 13: 36 here against 24 in the
# presets re-measured a run's final_state.npz 0.3 deg away from its result.json).
DEFAULT_N_SECTORS = 24
CARDINAL_DIRECTIONS = (("+x", 0.0), ("+y", 90.0), ("-x", 180.0), ("-y", 270.0))


@dataclass(frozen=True, eq=False)
class DirectionFit:
    """The envelope and fitted line along one direction from the pile centre."""

    name: str
    azimuth_deg: float
    angle_deg: float            # atan(|slope|), NaN when the slope could not be fitted
    slope: float                # dh/ds (negative on a pile flank)
    intercept_m: float          # height above the plate at s = 0 of the fitted line
    r2: float
    n_points: int
    fit_range_m: tuple[float, float]   # distances from the centre of the first/last fitted bin
    distance_m: np.ndarray      # bin centres, distance from the centre along the direction
    envelope_height_m: np.ndarray      # envelope height above the plate (NaN: empty bin)
    used: np.ndarray            # bool, bins in the fitted slope band
    fitted_angle_deg: float = float("nan")  # atan(|slope|) before the quality checks
    rejected: str | None = None  # why the flank is not a repose slope (angle_deg is then NaN)

    def to_dict(self) -> dict:
        return {
            "azimuth_deg": self.azimuth_deg,
            "angle_deg": _json_float(self.angle_deg),
            "fitted_angle_deg": _json_float(self.fitted_angle_deg),
            "slope": _json_float(self.slope),
            "r2": _json_float(self.r2),
            "n_points": self.n_points,
            "fit_from_m": _json_float(self.fit_range_m[0]),
            "fit_to_m": _json_float(self.fit_range_m[1]),
            "rejected": self.rejected,
        }


@dataclass(frozen=True, eq=False)
class ReposeMeasurement:
    """Repose angle of one pile: the paper's +X/+Y protractor readings and an all-round view."""

    angle_deg: float            # mean of +X and +Y (the paper's reading)
    angle_x_deg: float
    angle_y_deg: float
    angle_minus_x_deg: float
    angle_minus_y_deg: float
    all_round_mean_deg: float
    all_round_sd_deg: float
    all_round_min_deg: float
    all_round_max_deg: float
    centre: np.ndarray          # (2,) pile centre x, y in m
    pile_height_m: float        # highest sphere top above the plate
    n_particles: int            # spheres in the pile (strays excluded)
    n_strays: int               # spheres ignored (not linked to the pile, or below the plate)
    plate_z: float
    directions: dict[str, DirectionFit]      # "+x", "+y", "-x", "-y"
    sectors: tuple[DirectionFit, ...]        # n_sectors azimuths from +X counter-clockwise
    height_map_m: np.ndarray    # (ny, nx) highest surface above the plate, NaN where empty
    height_map_extent_m: tuple[float, float, float, float]   # x0, x1, y0, y1 (imshow order)
    settings: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()
    # whole-surface reading (demcal.measure.cone): wedges of the closed height map about a fitted cone axis
    cone_mean_deg: float = float("nan")      # mean over the accepted wedges: "angle_cone_deg"
    cone_sd_deg: float = float("nan")        # sample sd over the accepted wedges (lopsidedness)
    cone_axis: Any = None                    # ConeAxis, or None when no cone could be fitted
    wedges: tuple[DirectionFit, ...] = ()
    level: DirectionFit | None = None        # the equal-area profile's fit: "angle_level_deg"

    @property
    def n_rejected_sectors(self) -> int:
        return sum(f.rejected is not None for f in self.sectors)

    @property
    def n_rejected_wedges(self) -> int:
        return sum(f.rejected is not None for f in self.wedges)

    @property
    def fit_r2(self) -> dict[str, float]:
        """R^2 of the fitted line per cardinal direction."""
        return {name: fit.r2 for name, fit in self.directions.items()}

    @property
    def sector_angles_deg(self) -> np.ndarray:
        return np.array([fit.angle_deg for fit in self.sectors])

    @property
    def sector_azimuths_deg(self) -> np.ndarray:
        return np.array([fit.azimuth_deg for fit in self.sectors])

    def missing_readings(self) -> dict[str, str]:
        """Why each reading that is NaN has no value: {reading key: reason} (empty when all are there)."""
        def rejected(fits) -> str:
            return "; ".join(f"{f.name.upper() if f.name[0] in '+-' else f.name}: {f.rejected}" for f in fits
                             if f.rejected is not None) or "no flank fitted"

        why: dict[str, str] = {}
        if not math.isfinite(self.angle_deg):
            why["angle_deg"] = rejected(self.directions[d] for d in ("+x", "+y"))
        if not math.isfinite(self.all_round_mean_deg):
            why["angle_all_round_deg"] = f"all {len(self.sectors)} sectors rejected (e.g. " + \
                rejected(self.sectors[:1]) + ")"
        if self.wedges or self.cone_axis is not None or self.settings.get("n_wedges"):
            if not math.isfinite(self.cone_mean_deg):
                why["angle_cone_deg"] = ("no cone fitted to the surface (too few cells above the toe height)"
                                         if self.cone_axis is None else
                                         f"all {len(self.wedges)} wedges rejected (e.g. {rejected(self.wedges[:1])})")
        return why

    def to_dict(self) -> dict:
        """JSON-ready summary (NaN becomes None)."""
        return {
            "angle_deg": _json_float(self.angle_deg),
            "angle_x_deg": _json_float(self.angle_x_deg),
            "angle_y_deg": _json_float(self.angle_y_deg),
            "angle_minus_x_deg": _json_float(self.angle_minus_x_deg),
            "angle_minus_y_deg": _json_float(self.angle_minus_y_deg),
            "angle_all_round_deg": _json_float(self.all_round_mean_deg),
            "angle_all_round_sd_deg": _json_float(self.all_round_sd_deg),
            "angle_all_round_min_deg": _json_float(self.all_round_min_deg),
            "angle_all_round_max_deg": _json_float(self.all_round_max_deg),
            "n_particles": self.n_particles,
            "n_strays": self.n_strays,
            "centre_m": [float(self.centre[0]), float(self.centre[1])],
            "pile_height_m": _json_float(self.pile_height_m),
            "plate_z_m": self.plate_z,
            "fit_r2": {k: _json_float(v) for k, v in self.fit_r2.items()},
            "directions": {k: v.to_dict() for k, v in self.directions.items()},
            "sectors": [_short(f) for f in self.sectors],
            "n_rejected_sectors": self.n_rejected_sectors,
            "angle_cone_deg": _json_float(self.cone_mean_deg),
            "angle_cone_sd_deg": _json_float(self.cone_sd_deg),
            "angle_level_deg": None if self.level is None else _json_float(self.level.angle_deg),
            "level": None if self.level is None else _short(self.level),
            "cone": {
                "axis": None if self.cone_axis is None else self.cone_axis.to_dict(),
                "n_wedges": len(self.wedges),
                "n_rejected_wedges": self.n_rejected_wedges,
                "wedges": [_short(f) for f in self.wedges],
            },
            "settings": dict(self.settings),
            "warnings": list(self.warnings),
        }


def _short(f: DirectionFit) -> dict:
    return {"azimuth_deg": f.azimuth_deg, "angle_deg": _json_float(f.angle_deg),
            "fitted_angle_deg": _json_float(f.fitted_angle_deg), "r2": _json_float(f.r2),
            "n_points": f.n_points, "rejected": f.rejected}


def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


# ---------------------------------------------------------------------------
# input checks and pile selection


def _check_inputs(positions, radii, plate_z, n_sectors) -> tuple[np.ndarray, np.ndarray]:
    try:
        positions = np.asarray(positions, dtype=float)
        radii = np.asarray(radii, dtype=float)
    except (TypeError, ValueError) as exc:
        raise DemcalError(f"not numeric ({exc}); pass an (N, 3) array of metres", field="positions") from None
    if positions.ndim != 2 or positions.shape[1] != 3:
        raise DemcalError(f"must have shape (N, 3), got {positions.shape}", field="positions")
    if radii.ndim != 1 or radii.shape[0] != positions.shape[0]:
        raise DemcalError(
            f"must have shape (N,) with N = {positions.shape[0]} (one per position), got {radii.shape}",
            field="radii",
        )
    if positions.shape[0] < 10:
        raise DemcalError(f"a pile needs at least 10 particles, got {positions.shape[0]}", field="positions")
    if not np.all(np.isfinite(positions)):
        raise DemcalError("contains NaN or infinite values; drop those rows", field="positions")
    if not np.all(np.isfinite(radii)) or np.any(radii <= 0):
        raise DemcalError("every radius must be finite and > 0 (metres)", field="radii")
    if not math.isfinite(plate_z):
        raise DemcalError(f"must be finite, got {plate_z}", field="plate_z")
    if int(n_sectors) != n_sectors or n_sectors < 4:
        raise DemcalError(f"must be an integer >= 4, got {n_sectors}", field="n_sectors")
    return positions, radii


def pile_members(positions: np.ndarray, radii: np.ndarray, plate_z: float, contact_gap: float) -> np.ndarray:
    """Mask of the main pile: the near-contact-linked group with the largest sphere volume.

    Two spheres are linked when the gap between their surfaces is at most ``contact_gap``;
    spheres whose centre lies below the plate (fallen off it) never belong to the pile.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components
    from scipy.spatial import cKDTree

    n = positions.shape[0]
    on_plate = positions[:, 2] >= plate_z - radii
    tree = cKDTree(positions)
    pairs = tree.query_pairs(2.0 * float(radii.max()) + contact_gap, output_type="ndarray")
    if pairs.size:
        dist = np.linalg.norm(positions[pairs[:, 0]] - positions[pairs[:, 1]], axis=1)
        linked = dist <= radii[pairs[:, 0]] + radii[pairs[:, 1]] + contact_gap
        linked &= on_plate[pairs[:, 0]] & on_plate[pairs[:, 1]]
        pairs = pairs[linked]
    graph = coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])), shape=(n, n)) if len(pairs) else coo_matrix((n, n))
    _, labels = connected_components(graph, directed=False)
    volume = np.bincount(labels, weights=np.where(on_plate, radii**3, 0.0))
    return (labels == int(np.argmax(volume))) & on_plate


# ---------------------------------------------------------------------------
# height map and centre


def height_map(
    positions: np.ndarray, radii: np.ndarray, plate_z: float, cell: float
) -> tuple[np.ndarray, tuple[float, float, float, float]]:
    """Top-view height map: highest sphere surface above the plate over each cell centre.

    Returns (ny, nx) heights (NaN where no sphere covers the cell) and the extent
    (x0, x1, y0, y1) of the grid edges.
    """
    x0 = float(np.min(positions[:, 0] - radii)) - cell
    y0 = float(np.min(positions[:, 1] - radii)) - cell
    nx = int(math.ceil((float(np.max(positions[:, 0] + radii)) + cell - x0) / cell))
    ny = int(math.ceil((float(np.max(positions[:, 1] + radii)) + cell - y0) / cell))
    grid = np.full(nx * ny, -np.inf)
    ix = np.floor((positions[:, 0] - x0) / cell).astype(int)
    iy = np.floor((positions[:, 1] - y0) / cell).astype(int)
    # each sphere always marks its own cell (small spheres may miss every cell centre)
    np.maximum.at(grid, iy * nx + ix, positions[:, 2] + radii)
    reach = np.ceil(radii / cell).astype(int)
    for k in np.unique(reach):
        sel = np.nonzero(reach == k)[0]
        ox, oy = np.meshgrid(np.arange(-k, k + 1), np.arange(-k, k + 1))
        ox, oy = ox.ravel(), oy.ravel()
        cx = ix[sel, None] + ox[None, :]
        cy = iy[sel, None] + oy[None, :]
        dx = x0 + (cx + 0.5) * cell - positions[sel, 0, None]
        dy = y0 + (cy + 0.5) * cell - positions[sel, 1, None]
        inside = (dx**2 + dy**2 < radii[sel, None] ** 2) & (cx >= 0) & (cx < nx) & (cy >= 0) & (cy < ny)
        # upper surface of a sphere over a point of its disc
        top = positions[sel, 2, None] + np.sqrt(np.maximum(radii[sel, None] ** 2 - dx**2 - dy**2, 0.0))
        np.maximum.at(grid, (cy * nx + cx)[inside], top[inside])
    grid = grid.reshape(ny, nx) - plate_z
    grid[~np.isfinite(grid)] = np.nan
    return grid, (x0, x0 + nx * cell, y0, y0 + ny * cell)


def pile_centre(heights: np.ndarray, extent: tuple[float, float, float, float], level_fraction: float = 0.5) -> np.ndarray:
    """Centroid of the height map above ``level_fraction`` x peak, weighted by height above it."""
    ny, nx = heights.shape
    x0, x1, y0, y1 = extent
    xc = x0 + (np.arange(nx) + 0.5) * (x1 - x0) / nx
    yc = y0 + (np.arange(ny) + 0.5) * (y1 - y0) / ny
    h = np.nan_to_num(heights, nan=0.0)
    weight = np.clip(h - level_fraction * h.max(), 0.0, None)
    total = weight.sum()
    return np.array([(weight.sum(axis=0) * xc).sum() / total, (weight.sum(axis=1) * yc).sum() / total])


# ---------------------------------------------------------------------------
# envelopes and fits


def side_envelope(
    positions: np.ndarray,
    radii: np.ndarray,
    plate_z: float,
    centre: np.ndarray,
    azimuth_deg: float,
    strip_half_width: float,
    bin_width: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Envelope along a ray from the centre: highest sphere silhouette point per distance bin.

    Spheres whose centre lies ahead of the centre and within ``strip_half_width`` of the
    ray's vertical plane are taken; each is placed at its horizontal distance from the
    centre and seen as a circle of its radius (its side-view silhouette). Returns bin
    centres (distance from the centre, m) and the envelope height above the plate (NaN: empty).
    """
    phi = math.radians(azimuth_deg)
    rel = positions[:, :2] - centre[None, :]
    along = rel[:, 0] * math.cos(phi) + rel[:, 1] * math.sin(phi)
    across = -rel[:, 0] * math.sin(phi) + rel[:, 1] * math.cos(phi)
    sel = (np.abs(across) <= strip_half_width) & (along >= 0.0)
    # abscissa: horizontal distance from the centre (exact for a round cone seen off the ray)
    s = np.hypot(along[sel], across[sel])
    z, r = positions[sel, 2] - plate_z, radii[sel]
    if s.size == 0:
        return np.zeros(0), np.zeros(0)
    n_bins = int(math.ceil(float(np.max(s + r)) / bin_width)) + 1
    envelope = np.full(n_bins, -np.inf)
    centres = (np.arange(n_bins) + 0.5) * bin_width
    own = np.clip(np.floor(s / bin_width).astype(int), 0, n_bins - 1)
    # nearest bin: circle height at the bin centre, or the sphere centre height if the circle misses it
    np.maximum.at(envelope, own, z + np.sqrt(np.maximum(r**2 - (centres[own] - s) ** 2, 0.0)))
    k = int(math.ceil(float(r.max()) / bin_width)) + 1
    offsets = np.arange(-k, k + 1)
    idx = own[:, None] + offsets[None, :]
    ds = (idx + 0.5) * bin_width - s[:, None]
    inside = (np.abs(ds) < r[:, None]) & (idx >= 0) & (idx < n_bins)
    # silhouette of a sphere in the side view: z + sqrt(r^2 - ds^2)
    top = z[:, None] + np.sqrt(np.maximum(r[:, None] ** 2 - ds**2, 0.0))
    np.maximum.at(envelope, idx[inside], top[inside])
    envelope[~np.isfinite(envelope)] = np.nan
    return centres, envelope


def fit_direction(
    name: str,
    azimuth_deg: float,
    distance: np.ndarray,
    envelope: np.ndarray,
    *,
    top_fraction: float,
    toe_height_m: float,
    max_gap_bins: int,
    min_points: int,
    fit_method: str,
    segmented_trim: bool = True,
    pile_height_m: float | None = None,
    min_r2: float = 0.0,
    min_span_fraction: float = 0.0,
) -> DirectionFit:
    """Fit the slope band of one profile (envelope or wedge profile); a poor flank is rejected.

    The angle is NaN, with the reason in ``rejected``, when the band has fewer than
    ``min_points`` bins, the line rises outward, its R^2 is below ``min_r2`` or it drops less
    than ``min_span_fraction`` x ``pile_height_m`` (a plateau; `flank_rejection`).
    """
    nan = float("nan")
    if envelope.size == 0 or not np.isfinite(envelope).any():
        used = np.zeros(envelope.shape, dtype=bool)
        return DirectionFit(name, azimuth_deg, nan, nan, nan, nan, 0, (nan, nan), distance, envelope, used,
                            rejected="no pile along this direction")
    peak = float(np.nanmax(envelope))
    used = slope_band(envelope, peak, top_fraction, toe_height_m, max_gap_bins)
    if segmented_trim:
        used = trim_toe(distance, envelope, used, min_points=min_points, fit_method=fit_method)
    n_used = int(used.sum())
    if n_used < min_points:
        return DirectionFit(name, azimuth_deg, nan, nan, nan, nan, n_used, (nan, nan), distance, envelope, used,
                            rejected=f"too few points in the slope band ({n_used} < {min_points})")
    line = robust_line_fit(distance[used], envelope[used], fit_method)
    # repose angle from the flank slope: theta = atan(|dh/ds|); a flank must fall outward
    fitted = math.degrees(math.atan(abs(line.slope)))
    span = (float(distance[used][0]), float(distance[used][-1]))
    height = peak if pile_height_m is None else pile_height_m
    reason = flank_rejection(line.slope, line.r2, n_used, span, height, min_points=min_points,
                             min_r2=min_r2, min_span_fraction=min_span_fraction)
    return DirectionFit(name, azimuth_deg, fitted if reason is None else nan, line.slope, line.intercept, line.r2,
                        n_used, span, distance, envelope, used, fitted_angle_deg=fitted, rejected=reason)


# A particle radius no bulk material of this field has (grains, leaves, tubers: < 0.1 m); above it
# the pile was most likely saved in millimetres.
MAX_PLAUSIBLE_RADIUS_M = 0.1


def measure_repose_angle(
    positions,
    radii,
    plate_z: float = 0.0,
    n_sectors: int = DEFAULT_N_SECTORS,
    *,
    centre=None,
    bin_width: float | None = None,
    strip_half_width: float | None = None,
    top_fraction: float = 0.9,
    toe_fraction: float = 0.15,
    toe_min_diameters: float = 2.0,
    contact_gap: float | None = None,
    fit_method: str = "theil-sen",
    min_points: int = 5,
    segmented_trim: bool = True,
    min_r2: float = 0.5,
    min_span_fraction: float = 0.25,
    n_wedges: int = 24,
    closing_radius: float | None = None,
) -> ReposeMeasurement:
    """Measure the repose angle of a pile from sphere positions (N, 3) and radii (N,) in metres.

    Defaults (d = median sphere diameter): envelope bins d/2 wide, slab half-width 2.5 d,
    slope band from 90 % of the envelope's peak height down to max(15 % of the pile
    height, 2 d), a flattening toe or rounded top inside that band cut off by segmented
    regression (``segmented_trim``); strays (no chain of gaps <= d to the pile) ignored. ``centre`` (x, y) overrides the
    centre found from the height map.

    A flank (direction, sector or wedge) is rejected, with its reason, when its line has R^2
    below ``min_r2`` or drops less than ``min_span_fraction`` x the pile height (a plateau);
    rejected flanks are left out of every mean. The whole-surface reading (``n_wedges`` wedges
    of the height map closed with a disc of ``closing_radius``, default d, about a fitted cone
    axis; `demcal.measure.cone`) gives ``cone_mean_deg`` (``angle_cone_deg``); ``n_wedges=0``
    skips it.
    """
    positions, radii = _check_inputs(positions, radii, float(plate_z), n_sectors)
    check_band_rule(top_fraction, toe_fraction)
    if fit_method not in ("theil-sen", "huber"):
        raise DemcalError(f"unknown fit method {fit_method!r}; use 'theil-sen' or 'huber'", field="fit_method")
    diameter = 2.0 * float(np.median(radii))
    if diameter > 2.0 * MAX_PLAUSIBLE_RADIUS_M:  # the angle is scale-free, but heights and centres would be 1000x off
        warn(f"the median particle radius is {diameter / 2:.4g} m: positions and radii are read in metres; "
             "if the file is in millimetres, divide them by 1000", field="radii")
    bin_width = 0.5 * diameter if bin_width is None else float(bin_width)
    strip_half_width = 2.5 * diameter if strip_half_width is None else float(strip_half_width)
    contact_gap = diameter if contact_gap is None else float(contact_gap)
    for name, value in (("bin_width", bin_width), ("strip_half_width", strip_half_width)):
        if not value > 0:
            raise DemcalError(f"must be > 0 (metres), got {value}", field=name)
    if contact_gap < 0:
        raise DemcalError(f"must be >= 0 (metres), got {contact_gap}", field="contact_gap")
    if not 0.0 <= min_r2 < 1.0:
        raise DemcalError(f"must be in [0, 1), got {min_r2}", field="min_r2")
    if not 0.0 <= min_span_fraction < 1.0:
        raise DemcalError(f"must be in [0, 1), got {min_span_fraction}", field="min_span_fraction")
    if int(n_wedges) != n_wedges or not (n_wedges == 0 or n_wedges >= 4):
        raise DemcalError(f"must be 0 (no whole-surface reading) or an integer >= 4, got {n_wedges}", field="n_wedges")
    closing_radius = diameter if closing_radius is None else float(closing_radius)
    if not closing_radius > 0:
        raise DemcalError(f"must be > 0 (metres), got {closing_radius}", field="closing_radius")

    members = pile_members(positions, radii, float(plate_z), contact_gap)
    pile_pos, pile_r = positions[members], radii[members]
    pile_height = float(np.max(pile_pos[:, 2] + pile_r)) - plate_z if pile_pos.size else 0.0
    if pile_pos.shape[0] < 10 or pile_height < 2.0 * diameter:
        below = int(np.sum(positions[:, 2] < plate_z - radii))  # pile_members' test for "fallen off"
        where = (f"; {below} of {len(radii)} particles lie below plate_z = {plate_z:g} m (lowest centre at "
                 f"z = {float(positions[:, 2].min()):.4g} m)" if below else "")
        raise DemcalError(
            f"no pile found: the largest linked group has {pile_pos.shape[0]} particles and is "
            f"{pile_height * 1e3:.2f} mm high (< 2 median diameters = {2e3 * diameter:.2f} mm){where}; "
            "check plate_z and that the positions are the settled pile in metres",
            field="positions",
        )
    warnings: list[str] = []
    if pile_height < 8.0 * diameter:
        warnings.append(
            f"the pile is only {pile_height / diameter:.1f} median diameters high: its slope band spans a few "
            "particles, so the angle is noisy; a taller pile (more particles) reads better"
        )
    base = float(np.min(pile_pos[:, 2] - pile_r)) - plate_z
    if base > diameter:
        warnings.append(
            f"the pile's lowest sphere is {base * 1e3:.2f} mm above plate_z; is plate_z right?"
        )

    cell = max(0.5 * diameter, float(np.ptp(pile_pos[:, :2], axis=0).max()) / 400.0)
    heights, extent = height_map(pile_pos, pile_r, float(plate_z), cell)
    if centre is None:
        centre_xy = pile_centre(heights, extent)
    else:
        centre_xy = np.asarray(centre, dtype=float).reshape(-1)
        if centre_xy.shape != (2,) or not np.all(np.isfinite(centre_xy)):
            raise DemcalError(f"must be two finite numbers (x, y) in metres, got {centre!r}", field="centre")

    toe_height = max(toe_fraction * pile_height, toe_min_diameters * diameter)
    max_gap_bins = int(math.ceil(2.0 * diameter / bin_width))
    fit_kw = dict(top_fraction=top_fraction, toe_height_m=toe_height, max_gap_bins=max_gap_bins,
                  min_points=min_points, fit_method=fit_method, segmented_trim=segmented_trim,
                  pile_height_m=pile_height, min_r2=min_r2, min_span_fraction=min_span_fraction)

    def fit_along(name: str, azimuth: float) -> DirectionFit:
        s, h = side_envelope(pile_pos, pile_r, float(plate_z), centre_xy, azimuth, strip_half_width, bin_width)
        return fit_direction(name, azimuth, s, h, **fit_kw)

    directions = {name: fit_along(name, az) for name, az in CARDINAL_DIRECTIONS}
    sectors = tuple(fit_along(f"sector{k}", 360.0 * k / n_sectors) for k in range(int(n_sectors)))
    for fit in (*directions.values(), *sectors):
        if fit.rejected is not None:
            warnings.append(f"{fit.name} (azimuth {fit.azimuth_deg:g} deg) rejected: {fit.rejected}")
    sector_angles = np.array([f.angle_deg for f in sectors])
    valid = sector_angles[np.isfinite(sector_angles)]
    nan = float("nan")
    cone_axis, wedges, level = None, (), None
    if n_wedges:
        cone_axis, wedges, level = _whole_surface(heights, extent, centre_xy, diameter, pile_height, toe_height,
                                           int(n_wedges), closing_radius, bin_width, fit_kw)
        if cone_axis is None:
            warnings.append("no cone fitted to the surface: too few cells above the toe height")
        for fit in wedges:
            if fit.rejected is not None:
                warnings.append(f"wedge {fit.azimuth_deg:g} deg rejected: {fit.rejected}")
    wedge_angles = np.array([f.angle_deg for f in wedges])
    wedge_ok = wedge_angles[np.isfinite(wedge_angles)]
    angle_x, angle_y = directions["+x"].angle_deg, directions["+y"].angle_deg
    return ReposeMeasurement(
        # the paper's reading: mean of the +X and +Y protractor angles
        angle_deg=0.5 * (angle_x + angle_y),
        angle_x_deg=angle_x,
        angle_y_deg=angle_y,
        angle_minus_x_deg=directions["-x"].angle_deg,
        angle_minus_y_deg=directions["-y"].angle_deg,
        all_round_mean_deg=float(valid.mean()) if valid.size else nan,
        all_round_sd_deg=float(valid.std(ddof=1)) if valid.size > 1 else nan,
        all_round_min_deg=float(valid.min()) if valid.size else nan,
        all_round_max_deg=float(valid.max()) if valid.size else nan,
        centre=centre_xy,
        pile_height_m=pile_height,
        n_particles=int(members.sum()),
        n_strays=int((~members).sum()),
        plate_z=float(plate_z),
        directions=directions,
        sectors=sectors,
        height_map_m=heights,
        height_map_extent_m=extent,
        settings={
            "n_sectors": int(n_sectors), "bin_width_m": bin_width, "strip_half_width_m": strip_half_width,
            "top_fraction": top_fraction, "toe_fraction": toe_fraction, "toe_height_m": toe_height,
            "contact_gap_m": contact_gap, "fit_method": fit_method, "min_points": min_points,
            "segmented_trim": segmented_trim, "min_r2": min_r2, "min_span_fraction": min_span_fraction,
            "n_wedges": int(n_wedges), "closing_radius_m": closing_radius,
            "centre_given": centre is not None,
        },
        warnings=tuple(warnings),
        cone_mean_deg=float(wedge_ok.mean()) if wedge_ok.size else nan,
        cone_sd_deg=float(wedge_ok.std(ddof=1)) if wedge_ok.size > 1 else nan,
        cone_axis=cone_axis,
        wedges=wedges,
        level=level,
    )


def _whole_surface(heights, extent, centre_xy, diameter, pile_height, toe_height, n_wedges, closing_radius,
                   bin_width, fit_kw):
    """Cone axis and wedge fits of the closed height map (demcal.measure.cone)."""
    from demcal.measure.cone import closed_surface, coarsened, fit_cone_axis, level_profile, wedge_profile

    # the fit needs no finer map than ~d/2 cells over a 300 x 300 grid
    heights, extent = coarsened(heights, extent, max_cells=90_000)
    cell = (extent[1] - extent[0]) / heights.shape[1]
    surface = closed_surface(heights, cell, closing_radius)
    s, h = level_profile(surface, cell, max(bin_width, cell))
    level = fit_direction("level", float("nan"), s, h, **fit_kw)
    axis = fit_cone_axis(surface, extent, toe_height=toe_height, pile_height=pile_height, diameter=diameter,
                         centre_guess=centre_xy)
    if axis is None:
        return None, (), level
    axis_xy = np.array([axis.x_m, axis.y_m])
    wedges = []
    for k in range(n_wedges):
        lo, hi = 360.0 * k / n_wedges, 360.0 * (k + 1) / n_wedges
        s, h = wedge_profile(surface, extent, axis_xy, lo, hi, max(bin_width, cell))
        wedges.append(fit_direction(f"wedge{k}", 0.5 * (lo + hi), s, h, **fit_kw))
    return axis, tuple(wedges), level
