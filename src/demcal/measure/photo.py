"""Repose angle from a side photo of a physical pile (the paper measured 32.62 deg by hand in CAD).

Pipeline (scikit-image): grey image -> Gaussian smoothing -> Otsu threshold -> the class
that does NOT fill the top rows is the pile (dark-on-light or light-on-dark), or as told
-> small specks opened away, holes filled -> largest connected component -> top edge per
column, refined to sub-pixel where the smoothed intensity crosses the threshold -> height
profile above the base row -> left and right flanks fitted with the same slope-band rule
and robust line as the DEM piles (`demcal.measure.fitting`). Pixels are taken as square;
no scale is needed for an angle (``metres_per_pixel`` only converts the reported sizes).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demcal.errors import DemcalError, check_input_file
from demcal.measure.fitting import check_band_rule, robust_line_fit, slope_band, trim_toe

MAX_FIT_POINTS = 600
# A heap on a plate is solid from its top edge down to the plate: at least this fraction of the area
# under the top edge must be pile (synthetic piles, rough or not: >= 0.98; blobs in noise images: <= 0.7).
MIN_SOLID_FRACTION = 0.85
# A flank fit below this R^2 is not a straight slope: the angle is reported with a warning.
MIN_FLANK_R2 = 0.9


@dataclass(frozen=True, eq=False)
class FlankFit:
    """One flank of the photographed pile (profile in pixels, outward from the centre column)."""

    side: str                   # "left" or "right"
    angle_deg: float
    slope: float                # d(height px)/d(distance px), negative on a flank
    intercept_px: float
    r2: float
    n_points: int
    distance_px: np.ndarray     # outward distance from the centre column
    height_px: np.ndarray       # height above the base row (NaN: no pile in that column)
    used: np.ndarray            # bool, points in the slope band

    def to_dict(self) -> dict:
        return {"angle_deg": _json_float(self.angle_deg), "slope": _json_float(self.slope),
                "r2": _json_float(self.r2), "n_points": self.n_points}


@dataclass(frozen=True, eq=False)
class PhotoReposeMeasurement:
    """Repose angle read from a side photo: left and right flanks and their mean."""

    angle_deg: float            # mean of the left and right flank angles
    angle_left_deg: float
    angle_right_deg: float
    left: FlankFit
    right: FlankFit
    centre_col_px: float
    base_row_px: float
    top_edge_row_px: np.ndarray  # (n_cols,) sub-pixel top edge row per column (NaN: no pile)
    pile_height_px: float
    pile_width_px: float
    pile_is_dark: bool
    threshold: float            # Otsu threshold on the [0, 1] grey image
    image_shape: tuple[int, int]
    metres_per_pixel: float | None = None
    source: str = "<array>"
    solid_fraction: float = 1.0  # share of the area under the top edge that is pile
    warnings: tuple[str, ...] = ()

    @property
    def pile_height_m(self) -> float | None:
        return None if self.metres_per_pixel is None else self.pile_height_px * self.metres_per_pixel

    @property
    def pile_width_m(self) -> float | None:
        return None if self.metres_per_pixel is None else self.pile_width_px * self.metres_per_pixel

    def to_dict(self) -> dict:
        return {
            "angle_deg": _json_float(self.angle_deg),
            "angle_left_deg": _json_float(self.angle_left_deg),
            "angle_right_deg": _json_float(self.angle_right_deg),
            "left": self.left.to_dict(),
            "right": self.right.to_dict(),
            "centre_col_px": self.centre_col_px,
            "base_row_px": self.base_row_px,
            "pile_height_px": self.pile_height_px,
            "pile_width_px": self.pile_width_px,
            "pile_height_m": self.pile_height_m,
            "pile_width_m": self.pile_width_m,
            "pile_is_dark": self.pile_is_dark,
            "threshold": self.threshold,
            "image_shape": list(self.image_shape),
            "source": self.source,
            "solid_fraction": self.solid_fraction,
            "warnings": list(self.warnings),
        }


def _json_float(value: float) -> float | None:
    value = float(value)
    return value if math.isfinite(value) else None


def load_grey_image(image) -> tuple[np.ndarray, str]:
    """A 2-D float image in [0, 1] from a path (any format Pillow reads) or an array."""
    if isinstance(image, (str, Path)):
        from PIL import Image

        path = check_input_file(image, field="image", what="image file (PNG, JPEG, TIFF)")
        try:
            with Image.open(path) as handle:
                data = np.asarray(handle.convert("RGB") if handle.mode in ("P", "PA", "CMYK", "YCbCr", "LAB", "HSV")
                                  else handle)
        except Exception as exc:  # Pillow raises several types for a bad or truncated file
            raise DemcalError(f"cannot read {path} as an image ({type(exc).__name__}); "
                              "give a PNG, JPEG or TIFF photo", field="image") from None
        source = str(path)
    else:
        data, source = np.asarray(image), "<array>"
    data = np.asarray(data)
    if data.ndim == 3 and data.shape[2] in (3, 4):
        from skimage.color import rgb2gray

        data = rgb2gray(data[..., :3])
    elif data.ndim == 3 and data.shape[2] == 1:
        data = data[..., 0]
    if data.ndim != 2 or min(data.shape) < 16:
        raise DemcalError(f"expected a 2-D grey or RGB image at least 16 px each way, got shape {data.shape}",
                          field="image")
    data = data.astype(float)
    lo, hi = float(np.min(data)), float(np.max(data))
    if not hi > lo:
        raise DemcalError("no pile found: the image is uniform", field="image")
    return (data - lo) / (hi - lo), source


def _pile_mask(smooth: np.ndarray, threshold: float, pile_is_dark: bool) -> np.ndarray:
    from scipy.ndimage import binary_fill_holes, binary_opening
    from skimage.measure import label
    from skimage.morphology import disk

    fg = smooth < threshold if pile_is_dark else smooth > threshold
    # open away specks narrower than ~5 px, then fill holes (shadows, gaps between leaves)
    fg = binary_fill_holes(binary_opening(fg, structure=disk(2)))
    labels = label(fg, connectivity=2)
    if labels.max() == 0:
        return np.zeros_like(fg)
    counts = np.bincount(labels.ravel())
    counts[0] = 0
    return labels == int(np.argmax(counts))


def _top_edge(mask: np.ndarray, smooth: np.ndarray, threshold: float) -> np.ndarray:
    """Sub-pixel row of the top edge per column (pixel i spans rows [i, i+1)); NaN where empty."""
    n_rows, n_cols = mask.shape
    has = mask.any(axis=0)
    first = np.where(has, np.argmax(mask, axis=0), 0)
    edge = np.where(has, first.astype(float), np.nan)
    cols = np.nonzero(has & (first > 0))[0]
    above = smooth[first[cols] - 1, cols]
    below = smooth[first[cols], cols]
    span = below - above
    with np.errstate(divide="ignore", invalid="ignore"):
        frac = (threshold - above) / span
    ok = np.isfinite(frac) & (frac >= 0) & (frac <= 1)
    # threshold crossing between the centres of the rows above and at the mask's first row
    edge[cols[ok]] = first[cols[ok]] - 0.5 + frac[ok]
    return edge


def _fit_flank(side, distance, height, peak, top_fraction, toe_height, fit_method, min_points,
               segmented_trim) -> FlankFit:
    used = slope_band(height, peak, top_fraction, toe_height, max_gap=3)
    if segmented_trim:
        used = trim_toe(distance, height, used, min_points=min_points, fit_method=fit_method)
    nan = float("nan")
    n_used = int(used.sum())
    if n_used < min_points:
        return FlankFit(side, nan, nan, nan, nan, n_used, distance, height, used)
    idx = np.nonzero(used)[0]
    if idx.size > MAX_FIT_POINTS:
        idx = idx[np.linspace(0, idx.size - 1, MAX_FIT_POINTS).round().astype(int)]
    line = robust_line_fit(distance[idx], height[idx], fit_method)
    # repose angle from the flank slope: theta = atan(|dh/ds|); a flank must fall outward
    angle = math.degrees(math.atan(abs(line.slope))) if line.slope < 0 else nan
    return FlankFit(side, angle, line.slope, line.intercept, line.r2, n_used, distance, height, used)


def measure_repose_photo(
    image,
    *,
    pile_is_dark: bool | None = None,
    base_row: float | None = None,
    top_fraction: float = 0.9,
    toe_fraction: float = 0.15,
    toe_min_px: float = 3.0,
    smoothing_sigma_px: float = 1.0,
    metres_per_pixel: float | None = None,
    fit_method: str = "theil-sen",
    min_points: int = 10,
    segmented_trim: bool = True,
) -> PhotoReposeMeasurement:
    """Measure the repose angle from a side photo (path or array) of a pile on a horizontal plate.

    ``pile_is_dark``: None decides from the image (the top rows are background);
    ``base_row``: pixel row of the plate surface, default the pile's lowest row (or the
    plate band's top edge when the pile's region spans the whole width).
    """
    from skimage.filters import gaussian, threshold_otsu

    check_band_rule(top_fraction, toe_fraction)
    if metres_per_pixel is not None and not (math.isfinite(metres_per_pixel) and metres_per_pixel > 0):
        raise DemcalError(f"must be a finite number > 0, got {metres_per_pixel}", field="metres_per_pixel")
    grey, source = load_grey_image(image)
    smooth = gaussian(grey, sigma=smoothing_sigma_px) if smoothing_sigma_px > 0 else grey
    threshold = float(threshold_otsu(smooth))
    n_rows, n_cols = smooth.shape
    if pile_is_dark is None:
        top_band = smooth[: max(2, n_rows // 20)]
        pile_is_dark = bool(np.mean(top_band > threshold) > 0.5)
    mask = _pile_mask(smooth, threshold, pile_is_dark)
    area = int(mask.sum())
    if area < 0.005 * mask.size:
        raise DemcalError(
            f"no pile found in {source}: the largest {'dark' if pile_is_dark else 'light'} region covers "
            f"{100.0 * area / mask.size:.2f} % of the image; use a side photo with the pile against a plain "
            "background, or set pile_is_dark", field="image")
    if mask[0].any():
        raise DemcalError(f"no pile found in {source}: the segmented region reaches the top edge of the "
                          "image; leave background above the pile or set pile_is_dark", field="image")
    edge = _top_edge(mask, smooth, threshold)
    if base_row is None:
        rows_any = np.nonzero(mask.any(axis=1))[0]
        bottom = float(rows_any.max() + 1)
        spans_width = bool(mask[:, 0].any() and mask[:, -1].any())
        if spans_width:
            # the pile stands on a plate band crossing the image: its top edge at both sides
            outer = max(3, n_cols // 30)
            base = float(np.nanmedian(np.concatenate([edge[:outer], edge[-outer:]])))
        else:
            base = bottom
    else:
        base = float(base_row)
        if not (math.isfinite(base) and 0 < base <= n_rows):
            raise DemcalError(f"must be a pixel row inside the image (1..{n_rows}), got {base_row}", field="base_row")
    height = base - edge
    height[height < 0] = 0.0
    peak = float(np.nanmax(height))
    if not peak >= 4 * toe_min_px:
        raise DemcalError(f"no pile found in {source}: the segmented region is only {peak:.1f} px high",
                          field="image")
    solid = solid_fraction(mask, edge, base)
    if solid < MIN_SOLID_FRACTION:
        raise DemcalError(
            f"no pile found in {source}: the largest {'dark' if pile_is_dark else 'light'} region is not a heap "
            f"standing on a plate (only {100 * solid:.0f} % of the area under its top edge belongs to it; a pile "
            f"fills >= {100 * MIN_SOLID_FRACTION:.0f} %); use a side photo of the pile against a plain background, "
            "or set pile_is_dark / base_row", field="image")
    weight = np.clip(np.nan_to_num(height) - 0.5 * peak, 0.0, None)
    cols = np.arange(n_cols) + 0.5
    # pile centre: centroid of the profile above half the peak height, weighted by height above it
    centre = float((weight * cols).sum() / weight.sum())
    toe_height = max(toe_fraction * peak, toe_min_px)
    right_idx = np.nonzero(cols >= centre)[0]
    left_idx = np.nonzero(cols < centre)[0][::-1]
    kw = dict(peak=peak, top_fraction=top_fraction, toe_height=toe_height, fit_method=fit_method,
              min_points=min_points, segmented_trim=segmented_trim)
    right = _fit_flank("right", cols[right_idx] - centre, height[right_idx], **kw)
    left = _fit_flank("left", centre - cols[left_idx], height[left_idx], **kw)
    present = np.nonzero(np.isfinite(height) & (height > 0))[0]
    notes = tuple(w for f in (left, right) for w in [_flank_warning(f, min_points)] if w)
    return PhotoReposeMeasurement(
        angle_deg=0.5 * (left.angle_deg + right.angle_deg),
        angle_left_deg=left.angle_deg,
        angle_right_deg=right.angle_deg,
        left=left,
        right=right,
        centre_col_px=centre,
        base_row_px=base,
        top_edge_row_px=edge,
        pile_height_px=peak,
        pile_width_px=float(present.max() - present.min() + 1) if present.size else 0.0,
        pile_is_dark=bool(pile_is_dark),
        threshold=threshold,
        image_shape=(int(n_rows), int(n_cols)),
        metres_per_pixel=metres_per_pixel,
        source=source,
        solid_fraction=solid,
        warnings=notes,
    )


def solid_fraction(mask: np.ndarray, edge: np.ndarray, base: float) -> float:
    """Share of the area between the top edge and the base row that the pile region fills."""
    top = np.ceil(np.nan_to_num(edge, nan=base)).astype(int)
    bottom = int(math.floor(base))
    rows = np.arange(mask.shape[0])[:, None]
    under = (rows >= top[None, :]) & (rows < bottom)
    total = int(under.sum())
    return float((mask & under).sum() / total) if total else 0.0


def _flank_warning(flank: FlankFit, min_points: int) -> str:
    """Why a flank has no angle, or why its angle is unreliable; '' when it is fine."""
    if not math.isfinite(flank.angle_deg):
        if flank.n_points < min_points:
            return (f"{flank.side} flank: no angle, only {flank.n_points} edge points in the slope band "
                    f"(needs {min_points}); photograph the whole flank against a plain background")
        return f"{flank.side} flank: no angle, the fitted edge does not fall outward (slope {flank.slope:+.3g})"
    if not flank.r2 >= MIN_FLANK_R2:
        return (f"{flank.side} flank is not a straight slope (R2 {flank.r2:.2f} < {MIN_FLANK_R2}): its "
                f"{flank.angle_deg:.1f} deg is unreliable")
    return ""
