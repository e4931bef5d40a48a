"""Pictures of a measured pile (matplotlib, Agg backend): side view like the paper's Figure 9,
top-view height map, and the photo measurement overlay."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from demcal.errors import DemcalError


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def _output_path(path) -> Path:
    path = Path(path)
    if path.suffix.lower() != ".png":
        raise DemcalError(f"picture path must end in .png, got {path}", field="plot")
    if not path.parent.exists():
        raise DemcalError(f"folder {path.parent} does not exist; create it or choose another path", field="plot")
    return path


def _draw_direction(ax, fit, sign: float, colour: str, label: str) -> None:
    mm = 1e3
    s = fit.distance_m * mm * sign
    ax.plot(s, fit.envelope_height_m * mm, color=colour, lw=0.9, alpha=0.8)
    if fit.used.any():
        ax.plot(s[fit.used], fit.envelope_height_m[fit.used] * mm, ".", color=colour, ms=3)
    if math.isfinite(fit.angle_deg):
        lo, hi = fit.fit_range_m
        pad = 0.15 * (hi - lo)
        d = np.array([max(lo - pad, 0.0), hi + pad])
        ax.plot(d * mm * sign, (fit.intercept_m + fit.slope * d) * mm, "--", color="k", lw=1.4)
        mid = 0.5 * (lo + hi)
        ax.annotate(
            f"{label}: {fit.angle_deg:.2f}°\nR² {fit.r2:.3f}, {fit.n_points} pts",
            xy=(mid * mm * sign, (fit.intercept_m + fit.slope * mid) * mm),
            xytext=(12 * sign, 18), textcoords="offset points", ha="left" if sign > 0 else "right",
            fontsize=9, color=colour, bbox=dict(boxstyle="round", fc="white", ec=colour, alpha=0.85),
        )
    else:
        reason = getattr(fit, "rejected", None) or "no fit"
        fitted = getattr(fit, "fitted_angle_deg", float("nan"))
        if math.isfinite(fitted) and fit.used.any():
            # the rejected line, for the record (not part of any mean)
            lo, hi = fit.fit_range_m
            d = np.array([lo, hi])
            ax.plot(d * mm * sign, (fit.intercept_m + fit.slope * d) * mm, ":", color="0.4", lw=1.2)
            reason = f"{fitted:.1f}° rejected: {reason}"
        ax.text(0.98 if sign > 0 else 0.02, 0.9, f"{label}: {reason}", transform=ax.transAxes,
                ha="right" if sign > 0 else "left", color=colour, fontsize=8, wrap=True)


def plot_side_view(measurement, path, positions=None, radii=None, title: str | None = None) -> Path:
    """PNG side view: sections through the centre along X and Y with envelopes, fitted lines, angles.

    With ``positions``/``radii`` the spheres of each slab are drawn as circles.
    """
    from matplotlib.collections import EllipseCollection

    path = _output_path(path)
    plt = _pyplot()
    m = measurement
    mm = 1e3
    fig, axes = plt.subplots(2, 1, figsize=(10, 7.5), constrained_layout=True)
    half = m.settings.get("strip_half_width_m", 0.0)
    for ax, axis, (pos_name, neg_name), colours in (
        (axes[0], 0, ("+x", "-x"), ("tab:red", "tab:orange")),
        (axes[1], 1, ("+y", "-y"), ("tab:blue", "tab:cyan")),
    ):
        if positions is not None and radii is not None:
            p = np.asarray(positions, dtype=float)
            r = np.asarray(radii, dtype=float)
            across = p[:, 1 - axis] - m.centre[1 - axis]
            sel = np.abs(across) <= half
            xs = (p[sel, axis] - m.centre[axis]) * mm
            zs = (p[sel, 2] - m.plate_z) * mm
            diam = 2 * r[sel] * mm
            ax.add_collection(EllipseCollection(diam, diam, np.zeros_like(diam), units="xy",
                                                offsets=np.column_stack([xs, zs]),
                                                offset_transform=ax.transData,
                                                facecolors="#c8d9a8", edgecolors="#6b8e23", linewidths=0.3))
        _draw_direction(ax, m.directions[pos_name], +1.0, colours[0], pos_name.upper())
        _draw_direction(ax, m.directions[neg_name], -1.0, colours[1], neg_name.upper())
        ax.axhline(0.0, color="0.3", lw=1.0)
        ax.axvline(0.0, color="0.6", lw=0.8, ls=":")
        ax.set_aspect("equal")
        reach = max([10.0 / mm] + [float(f.distance_m[np.isfinite(f.envelope_height_m)].max())
                                   for f in (m.directions[pos_name], m.directions[neg_name])
                                   if np.isfinite(f.envelope_height_m).any()]) * mm
        ax.set_xlim(-reach, reach)
        ax.set_ylim(-0.05 * m.pile_height_m * mm, 1.5 * m.pile_height_m * mm)
        name = "XZ" if axis == 0 else "YZ"
        ax.set_xlabel(f"{'x' if axis == 0 else 'y'} from pile centre (mm)")
        ax.set_ylabel("height above plate (mm)")
        ax.set_title(f"{name} section through the centre (slab ±{half * mm:.1f} mm)", fontsize=10)
    heading = title or "Repose angle"
    whole = ""
    if getattr(m, "wedges", ()):
        whole = (f"\nwhole surface: wedges {m.cone_mean_deg:.2f} ± {m.cone_sd_deg:.2f}° "
                 f"({len(m.wedges) - m.n_rejected_wedges} of {len(m.wedges)} accepted), "
                 f"equal-area {m.level.angle_deg:.2f}°")
    fig.suptitle(
        f"{heading}: {m.angle_deg:.2f}° (mean of +X {m.angle_x_deg:.2f}° and +Y {m.angle_y_deg:.2f}°); "
        f"all round {m.all_round_mean_deg:.2f} ± {m.all_round_sd_deg:.2f}° "
        f"({len(m.sectors) - m.n_rejected_sectors} of {len(m.sectors)} sectors), n = {m.n_particles}{whole}",
        fontsize=10,
    )
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_height_map(measurement, path, title: str | None = None) -> Path:
    """PNG top view: height map with contours, centre and the +-X/+-Y rays, and angle vs azimuth."""
    path = _output_path(path)
    plt = _pyplot()
    m = measurement
    mm = 1e3
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(12, 5.2), constrained_layout=True,
                                  gridspec_kw={"width_ratios": [1.15, 1]})
    x0, x1, y0, y1 = (v * mm for v in m.height_map_extent_m)
    img = ax.imshow(m.height_map_m * mm, origin="lower", extent=(x0, x1, y0, y1), cmap="viridis")
    fig.colorbar(img, ax=ax, label="height above plate (mm)", shrink=0.85)
    ny, nx = m.height_map_m.shape
    xs = np.linspace(x0, x1, nx, endpoint=False) + 0.5 * (x1 - x0) / nx
    ys = np.linspace(y0, y1, ny, endpoint=False) + 0.5 * (y1 - y0) / ny
    levels = np.linspace(0.1, 0.9, 5) * m.pile_height_m * mm
    ax.contour(xs, ys, np.nan_to_num(m.height_map_m * mm), levels=levels, colors="white", linewidths=0.6)
    cx, cy = m.centre * mm
    for name, fit in m.directions.items():
        phi = math.radians(fit.azimuth_deg)
        if math.isfinite(fit.angle_deg):
            lo, hi = fit.fit_range_m
            ax.plot([cx + lo * mm * math.cos(phi), cx + hi * mm * math.cos(phi)],
                    [cy + lo * mm * math.sin(phi), cy + hi * mm * math.sin(phi)], color="red", lw=2)
            ax.text(cx + hi * mm * math.cos(phi), cy + hi * mm * math.sin(phi), f"{name.upper()} {fit.angle_deg:.1f}°",
                    color="white", fontsize=8, ha="center", va="center",
                    bbox=dict(boxstyle="round", fc="black", alpha=0.5))
    ax.plot(cx, cy, "r+", ms=12, mew=2)
    axis = getattr(m, "cone_axis", None)
    if axis is not None:
        ax.plot(axis.x_m * mm, axis.y_m * mm, "x", color="orange", ms=10, mew=2, label="cone axis")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_title(f"top view; centre ({cx:.1f}, {cy:.1f}) mm; red: fitted slope bands", fontsize=10)
    az = m.sector_azimuths_deg
    ang = m.sector_angles_deg
    ax2.plot(az, ang, "o-", color="tab:green", ms=4, label="sectors")
    rejected = [f for f in m.sectors if getattr(f, "rejected", None) and math.isfinite(f.fitted_angle_deg)]
    if rejected:
        ax2.plot([f.azimuth_deg for f in rejected], [f.fitted_angle_deg for f in rejected], "x", color="0.4",
                 ms=6, label="sectors rejected (fitted value)")
    if math.isfinite(m.all_round_mean_deg):
        ax2.axhline(m.all_round_mean_deg, color="tab:green", ls="--", lw=1,
                    label=f"all-round mean {m.all_round_mean_deg:.2f} ± {m.all_round_sd_deg:.2f}°")
    wedges = getattr(m, "wedges", ())
    if wedges:
        ax2.plot([w.azimuth_deg for w in wedges], [w.angle_deg for w in wedges], "^-", color="tab:purple", ms=4,
                 lw=0.8, label="wedges (whole surface)")
        if math.isfinite(m.cone_mean_deg):
            ax2.axhline(m.cone_mean_deg, color="tab:purple", ls="--", lw=1,
                        label=f"wedge mean {m.cone_mean_deg:.2f} ± {m.cone_sd_deg:.2f}°")
    for name, fit in m.directions.items():
        ax2.plot(fit.azimuth_deg, fit.angle_deg, "s", color="red", ms=7)
        ax2.annotate(name.upper(), (fit.azimuth_deg, fit.angle_deg), textcoords="offset points", xytext=(4, 6),
                     fontsize=8)
    ax2.set_xlabel("azimuth from +X (deg)")
    ax2.set_ylabel("repose angle (deg)")
    ax2.set_xticks(range(0, 361, 45))
    ax2.legend(loc="best", fontsize=8)
    ax2.grid(alpha=0.3)
    fig.suptitle(title or "Pile height map and repose angle all round", fontsize=11)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def plot_photo_measurement(measurement, image, path) -> Path:
    """PNG overlay on the photo: detected top edge, base row, fitted flank lines and angles."""
    from demcal.measure.photo import load_grey_image

    path = _output_path(path)
    plt = _pyplot()
    m = measurement
    grey, _ = load_grey_image(image)
    n_rows, n_cols = grey.shape
    fig, ax = plt.subplots(figsize=(9, 9 * n_rows / n_cols + 0.6), constrained_layout=True)
    ax.imshow(grey, cmap="gray", extent=(0, n_cols, n_rows, 0))
    cols = np.arange(n_cols) + 0.5
    ax.plot(cols, m.top_edge_row_px, color="yellow", lw=0.8, label="top edge")
    ax.axhline(m.base_row_px, color="cyan", lw=0.8, label="base")
    for fit, sign, colour in ((m.left, -1.0, "tab:red"), (m.right, 1.0, "tab:orange")):
        if not math.isfinite(fit.angle_deg):
            continue
        d = fit.distance_px[fit.used]
        dd = np.array([d.min(), d.max()])
        ax.plot(m.centre_col_px + sign * dd, m.base_row_px - (fit.intercept_px + fit.slope * dd), "--",
                color=colour, lw=2)
        mid = dd.mean()
        ax.annotate(f"{fit.side}: {fit.angle_deg:.2f}°", (m.centre_col_px + sign * mid,
                    m.base_row_px - (fit.intercept_px + fit.slope * mid)), textcoords="offset points",
                    xytext=(20 * sign, -20), color=colour, fontsize=10,
                    bbox=dict(boxstyle="round", fc="white", alpha=0.8))
    ax.set_title(f"repose angle {m.angle_deg:.2f}° (left {m.angle_left_deg:.2f}°, right {m.angle_right_deg:.2f}°)")
    ax.legend(loc="upper right", fontsize=8)
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path
