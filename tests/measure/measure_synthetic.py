"""Synthetic piles and photos of KNOWN geometry for the measurement tests.

Nothing here calls demcal: the geometry (cone angles, centre, top, toe) is set by hand and
the tests compare demcal's measurement with it.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree


def pile_surface(x, y, *, angle_x_deg, angle_y_deg, base_radius_x, top_fraction, toe_height, toe_slope_ratio,
                 dome_fraction=None, lopsided_deg=0.0, lopsided_azimuth_deg=0.0):
    """Height of an (elliptic) cone with a flattened or rounded top and a toe run-out skirt.

    Along +-X the flank slope is tan(angle_x), along +-Y tan(angle_y). A lopsided pile
    (``lopsided_deg`` != 0, round: angle_y = angle_x) has the flank angle
    angle_x + lopsided_deg cos(phi - lopsided_azimuth) at azimuth phi about the apex: steep on one
    side, gentle on the other, its apex off the centre of its footprint. The cone is cut
    flat at ``top_fraction`` of its apex height, or, with ``dome_fraction``, capped by a
    paraboloid tangent to the cone where it has dropped ``dome_fraction`` x apex height
    (a rounded top); below ``toe_height`` the surface continues with ``toe_slope_ratio``
    times the flank slope (a concave run-out) down to the plate.
    """
    kx, ky = math.tan(math.radians(angle_x_deg)), math.tan(math.radians(angle_y_deg))
    apex = kx * base_radius_x
    # "cone level": height drop from the apex, elliptic in x, y
    q = np.sqrt((kx * x) ** 2 + (ky * y) ** 2)
    if lopsided_deg:
        # the flank angle varies with azimuth: q = rho tan(theta(phi))
        phi = np.arctan2(y, x)
        theta = np.radians(angle_x_deg + lopsided_deg * np.cos(phi - math.radians(lopsided_azimuth_deg)))
        q = np.hypot(x, y) * np.tan(theta)
    if dome_fraction is None:
        cone = np.minimum(apex - q, top_fraction * apex)
    else:
        # paraboloid cap: same height and slope as the cone at q_t
        q_t = dome_fraction * apex
        cone = np.where(q < q_t, apex - q_t + (q_t**2 - q**2) / (2 * q_t), apex - q)
    toe = toe_height - toe_slope_ratio * (q - (apex - toe_height))
    return np.maximum(np.maximum(cone, toe), 0.0)


def synthetic_pile(
    angle_x_deg: float,
    angle_y_deg: float | None = None,
    *,
    seed: int = 0,
    centre=(0.013, -0.021),
    base_radius_x: float = 0.08,
    top_fraction: float = 0.8,
    toe_height: float = 3e-3,
    toe_slope_ratio: float = 0.25,
    r_range=(0.25e-3, 2e-3),
    noise: float = 0.1e-3,
    surface_coverage: float = 6.0,
    interior_fill: float = 2.0,
    max_overlap: float = 0.2,
    dome_fraction: float | None = None,
    lopsided_deg: float = 0.0,
    lopsided_azimuth_deg: float = 0.0,
    n_strays: int = 6,
    plate_z: float = 0.0,
):
    """Random spheres filling a cone pile, surface layer touching the surface; returns (positions, radii).

    Spheres of radius in ``r_range`` are placed with their centre at least one radius
    (measured normal to the local surface) below the surface, most of the surface layer
    within a fraction of a radius of touching it; candidates overlapping an already kept
    sphere by more than ``max_overlap`` of the radius sum are dropped; Gaussian
    position noise is added; a few stray spheres lie on the plate well away from the pile,
    one of them on the +X axis.
    """
    rng = np.random.default_rng(seed)
    angle_y_deg = angle_x_deg if angle_y_deg is None else angle_y_deg
    geom = dict(angle_x_deg=angle_x_deg, angle_y_deg=angle_y_deg, base_radius_x=base_radius_x,
                top_fraction=top_fraction, toe_height=toe_height, toe_slope_ratio=toe_slope_ratio,
                dome_fraction=dome_fraction, lopsided_deg=lopsided_deg, lopsided_azimuth_deg=lopsided_azimuth_deg)
    kx = math.tan(math.radians(angle_x_deg - abs(lopsided_deg)))
    ky = math.tan(math.radians(angle_y_deg - abs(lopsided_deg)))
    apex = math.tan(math.radians(angle_x_deg)) * base_radius_x
    # the toe reaches the plate at cone level q = apex - toe_height + toe_height / ratio
    q_edge = apex - toe_height + toe_height / toe_slope_ratio
    reach_x, reach_y = q_edge / kx, q_edge / ky

    def surface(x, y):
        return pile_surface(x, y, **geom)

    def sample(n, surface_layer):
        # uniform over the footprint ellipse
        rho = np.sqrt(rng.uniform(0, 1, n))
        phi = rng.uniform(0, 2 * np.pi, n)
        x, y = reach_x * rho * np.cos(phi), reach_y * rho * np.sin(phi)
        r = rng.uniform(*r_range, n)
        h = surface(x, y)
        eps = 1e-5
        gx = (surface(x + eps, y) - surface(x - eps, y)) / (2 * eps)
        gy = (surface(x, y + eps) - surface(x, y - eps)) / (2 * eps)
        # vertical offset putting the sphere tangent to the local surface plane from below
        z_top = h - r * np.sqrt(1 + gx**2 + gy**2)
        if surface_layer:
            z = z_top - np.abs(rng.normal(0.0, 0.3, n)) * r
        else:
            z = rng.uniform(0, 1, n) * (z_top - r) + r
        keep = z >= r
        return np.column_stack([x, y, z])[keep], r[keep]

    # candidate counts from the pile's footprint area and volume (before overlap thinning)
    footprint = math.pi * reach_x * reach_y
    mean_area = math.pi * np.mean(np.linspace(*r_range, 101) ** 2)
    mean_volume = 4.0 / 3.0 * math.pi * np.mean(np.linspace(*r_range, 101) ** 3)
    gx, gy = np.meshgrid(np.linspace(-reach_x, reach_x, 200), np.linspace(-reach_y, reach_y, 200))
    volume = surface(gx, gy).mean() * 4 * reach_x * reach_y
    p1, r1 = sample(int(surface_coverage * footprint / mean_area), True)
    p2, r2 = sample(int(interior_fill * volume / mean_volume), False)
    pos = np.vstack([p1, p2])
    rad = np.concatenate([r1, r2])
    # greedy thinning in candidate order (surface layer first): a candidate is kept unless it
    # overlaps a kept sphere by more than ``max_overlap`` of the radius sum
    pairs = cKDTree(pos).query_pairs(r_range[1] * 2, output_type="ndarray")
    keep = np.ones(len(pos), dtype=bool)
    if pairs.size:
        d = np.linalg.norm(pos[pairs[:, 0]] - pos[pairs[:, 1]], axis=1)
        bad = pairs[d < (1.0 - max_overlap) * (rad[pairs[:, 0]] + rad[pairs[:, 1]])]
        bad = np.sort(bad, axis=1)
        earlier, later = bad[:, 0], bad[:, 1]
        # the same result as deciding candidates one by one in order, done in rounds:
        # 0 undecided, 1 kept, 2 dropped
        state = np.zeros(len(pos), dtype=np.int8)
        while (state == 0).any():
            decided_by = state[earlier]
            has_kept = np.zeros(len(pos), dtype=bool)
            has_kept[later[decided_by == 1]] = True
            has_open = np.zeros(len(pos), dtype=bool)
            has_open[later[decided_by == 0]] = True
            open_ = state == 0
            state[open_ & has_kept] = 2
            state[open_ & ~has_kept & ~has_open] = 1
        keep = state == 1
    pos, rad = pos[keep], rad[keep]
    pos = pos + rng.normal(0.0, noise, pos.shape)
    pos[:, 2] = np.maximum(pos[:, 2], rad)
    # strays: single spheres resting on the plate 1.4-2x the footprint away; one on +X
    phi = np.concatenate([[0.0], rng.uniform(0, 2 * np.pi, n_strays - 1)])
    dist = rng.uniform(1.4, 2.0, n_strays)
    sr = rng.uniform(*r_range, n_strays)
    strays = np.column_stack([reach_x * dist * np.cos(phi), reach_y * dist * np.sin(phi), sr])
    pos = np.vstack([pos, strays])
    rad = np.concatenate([rad, sr])
    pos[:, 0] += centre[0]
    pos[:, 1] += centre[1]
    pos[:, 2] += plate_z
    order = rng.permutation(len(pos))
    return pos[order], rad[order]


def synthetic_photo(
    angle_left_deg: float,
    angle_right_deg: float | None = None,
    *,
    seed: int = 0,
    width: int = 800,
    height: int = 500,
    base_row: float = 430.0,
    centre_col: float = 410.0,
    half_width_px: float = 330.0,
    top_fraction: float = 0.8,
    toe_height_px: float = 8.0,
    pile_dark: bool = True,
    blur_sigma: float = 1.2,
    noise_sd: float = 12.0,
    plate_band: bool = False,
    edge_roughness_px: float = 0.0,
    supersample: int = 4,
) -> np.ndarray:
    """A grey side 'photo' (uint8) of a pile: trapezoid flanks of the given angles, toe, noisy background.

    Rendered at ``supersample`` x resolution and block-averaged (anti-aliased edge), then
    blurred and given Gaussian pixel noise and a mild texture on the pile. With
    ``plate_band`` the pile stands on a full-width plate band of the pile's shade;
    ``edge_roughness_px`` adds a random bumpy outline (smoothed noise, that rms in px) as
    leaves sticking out of a real pile's surface.
    """
    from scipy.ndimage import gaussian_filter

    rng = np.random.default_rng(seed)
    angle_right_deg = angle_left_deg if angle_right_deg is None else angle_right_deg
    kl, kr = math.tan(math.radians(angle_left_deg)), math.tan(math.radians(angle_right_deg))
    apex = kl * half_width_px          # apex height (px) so that the left foot is half_width_px away
    ss = supersample
    cols = (np.arange(width * ss) + 0.5) / ss
    rows = (np.arange(height * ss) + 0.5) / ss
    ds = cols - centre_col
    q = np.where(ds < 0, -ds * kl, ds * kr)
    cone = np.minimum(apex - q, top_fraction * apex)
    toe = toe_height_px - 0.25 * (q - (apex - toe_height_px))
    profile = np.maximum(np.maximum(cone, toe), 0.0)   # height above the base row, px
    if edge_roughness_px > 0:
        bumps = gaussian_filter(rng.normal(0, 1, cols.size), 6.0 * ss)
        profile = np.where(profile > 0, np.maximum(profile + edge_roughness_px * bumps / bumps.std(), 0), 0)
    top_row = base_row - profile
    inside = (rows[:, None] >= top_row[None, :]) & (rows[:, None] <= base_row)
    if plate_band:
        inside |= (rows[:, None] > base_row) & (rows[:, None] <= base_row + 25)
    mask = inside.reshape(height, ss, width, ss).mean(axis=(1, 3))
    fg, bg = (60.0, 190.0) if pile_dark else (200.0, 70.0)
    texture = gaussian_filter(rng.normal(0, 18.0, (height, width)), 2.0)
    img = bg + (fg - bg) * mask + mask * texture
    img = gaussian_filter(img, blur_sigma) + rng.normal(0, noise_sd, img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)


def synthetic_leaf_pile(
    angle_deg: float,
    *,
    seed: int = 0,
    centre=(-0.008, 0.017),
    base_radius: float = 0.05,
    top_fraction: float = 0.8,
    sphere_radius: float = 0.5e-3,
    leaf_shape=(8, 4),
    tilt_sd_deg: float = 8.0,
    coverage: float = 2.5,
    n_interior: int = 4000,
):
    """A pile of leaf-like flat clusters (``leaf_shape`` spheres in a sheet) lying on a cone.

    Each leaf's mid-plane is the local surface plane shifted down by one sphere radius, with
    a random in-plane rotation and a random tilt (sd ``tilt_sd_deg``), so leaf edges stick
    out as on a real tea pile; below them, loose spheres fill the cone (no toe skirt here).
    Returns (positions, radii) of all spheres.
    """
    rng = np.random.default_rng(seed)
    k = math.tan(math.radians(angle_deg))
    apex = k * base_radius
    plateau = top_fraction * apex
    nu, nv = leaf_shape
    step = 2 * sphere_radius
    u, v = np.meshgrid((np.arange(nu) - (nu - 1) / 2) * step, (np.arange(nv) - (nv - 1) / 2) * step)
    local = np.column_stack([u.ravel(), v.ravel(), np.zeros(u.size)])
    leaf_area = nu * nv * step * step
    n_leaves = int(coverage * math.pi * base_radius**2 / leaf_area)
    rho = base_radius * np.sqrt(rng.uniform(0, 1, n_leaves))
    phi = rng.uniform(0, 2 * np.pi, n_leaves)
    spheres = []
    for i in range(n_leaves):
        x, y = rho[i] * math.cos(phi[i]), rho[i] * math.sin(phi[i])
        h = min(apex - k * rho[i], plateau)
        on_slope = apex - k * rho[i] < plateau
        # surface normal (cone flank or flat top)
        normal = np.array([k * math.cos(phi[i]), k * math.sin(phi[i]), 1.0]) if on_slope else np.array([0, 0, 1.0])
        normal /= np.linalg.norm(normal)
        # random tilt of the normal, then an orthonormal frame with a random in-plane rotation
        tilt = np.radians(rng.normal(0, tilt_sd_deg, 2))
        normal = normal + np.array([tilt[0], tilt[1], 0.0])
        normal /= np.linalg.norm(normal)
        a = np.cross(normal, [1.0, 0.0, 0.0] if abs(normal[0]) < 0.9 else [0.0, 1.0, 0.0])
        a /= np.linalg.norm(a)
        b = np.cross(normal, a)
        turn = rng.uniform(0, 2 * np.pi)
        e1 = math.cos(turn) * a + math.sin(turn) * b
        e2 = np.cross(normal, e1)
        centre_pt = np.array([x, y, h]) - sphere_radius * normal / normal[2]
        spheres.append(centre_pt + local[:, :1] * e1 + local[:, 1:2] * e2)
    leaves = np.vstack(spheres)
    leaves = leaves[leaves[:, 2] >= sphere_radius]
    # loose filler below the surface layer so the pile is one linked body
    rho = base_radius * np.sqrt(rng.uniform(0, 1, n_interior))
    phi = rng.uniform(0, 2 * np.pi, n_interior)
    top = np.minimum(apex - k * rho, plateau) - 3 * sphere_radius
    z = sphere_radius + rng.uniform(0, 1, n_interior) * np.maximum(top - sphere_radius, 0)
    filler = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), z])
    pos = np.vstack([leaves, filler])
    pos[:, 0] += centre[0]
    pos[:, 1] += centre[1]
    return pos, np.full(len(pos), sphere_radius)
