"""Whole-surface readings (demcal.measure.cone) and flank rejection, on piles of KNOWN geometry.

The wedge mean (``angle_cone_deg``) is held to the mean over azimuth of the set flank angle;
the equal-area reading (``angle_level_deg``) to the cone with the same area at every height,
computed here from the set geometry; the cone axis to the set apex.
"""

import json
import math

import numpy as np
import pytest

from demcal.errors import DemcalError
from demcal.measure import measure_repose_angle
from demcal.measure.fitting import flank_rejection
from demcal.measure.repose import fit_direction
from measure_synthetic import synthetic_leaf_pile, synthetic_pile

APEX = (0.013, -0.021)   # synthetic_pile's default centre


def equal_area_angle(angle_of_azimuth) -> float:
    """atan of the equal-area slope 1 / sqrt(mean_phi 1 / tan^2 theta(phi)): level sets of area
    (1/2) int ((h0 - h) / tan theta)^2 dphi = pi ((h0 - h) / t)^2."""
    phi = np.linspace(0.0, 2 * math.pi, 7201)[:-1]
    t = np.tan(np.radians(angle_of_azimuth(phi)))
    return math.degrees(math.atan(1.0 / math.sqrt(np.mean(1.0 / t**2))))


@pytest.mark.parametrize("angle", [20.0, 32.62, 40.0])
@pytest.mark.parametrize("seed", [0, 1])
def test_round_cone_every_reading(angle, seed):
    m = measure_repose_angle(*synthetic_pile(angle, seed=seed))
    assert abs(m.cone_mean_deg - angle) < 0.3
    assert abs(m.level.angle_deg - angle) < 0.3
    assert m.cone_sd_deg < 0.3
    assert m.n_rejected_wedges == 0 and m.level.rejected is None
    assert math.hypot(m.cone_axis.x_m - APEX[0], m.cone_axis.y_m - APEX[1]) < 0.5e-3
    d = json.loads(json.dumps(m.to_dict()))
    assert d["angle_cone_deg"] == pytest.approx(m.cone_mean_deg)
    assert d["angle_level_deg"] == pytest.approx(m.level.angle_deg)
    assert len(d["cone"]["wedges"]) == 24


def test_elliptic_cone_wedges_follow_the_azimuth():
    kx, ky = math.tan(math.radians(30.0)), math.tan(math.radians(35.0))

    def exact(phi):   # flank angle along azimuth phi of h = apex - sqrt((kx x)^2 + (ky y)^2)
        return np.degrees(np.arctan(np.sqrt((kx * np.cos(phi)) ** 2 + (ky * np.sin(phi)) ** 2)))

    m = measure_repose_angle(*synthetic_pile(30.0, 35.0, seed=2))
    wedge_az = np.radians([w.azimuth_deg for w in m.wedges])
    wedge_angle = np.array([w.angle_deg for w in m.wedges])
    # each wedge reads the mean flank angle over its 15 deg
    truth = np.array([exact(np.linspace(a - math.pi / 24, a + math.pi / 24, 31)).mean() for a in wedge_az])
    assert np.max(np.abs(wedge_angle - truth)) < 0.6
    assert abs(m.cone_mean_deg - exact(np.linspace(0, 2 * math.pi, 3601)[:-1]).mean()) < 0.3
    assert abs(m.level.angle_deg - math.degrees(math.atan(math.sqrt(kx * ky)))) < 0.3


@pytest.mark.parametrize("lopsided, azimuth", [(8.0, 30.0), (12.0, 200.0)])
def test_lopsided_pile_axis_on_the_apex_and_each_wedge_its_own_angle(lopsided, azimuth):
    """Flank angle 32.62 + lopsided cos(phi - azimuth): the apex sits off the footprint's centre,
    so the centroid of the top half misses it by several mm; the cone axis finds it."""
    m = measure_repose_angle(*synthetic_pile(32.62, seed=0, lopsided_deg=lopsided, lopsided_azimuth_deg=azimuth))

    def exact(phi):
        return 32.62 + lopsided * np.cos(phi - math.radians(azimuth))

    assert math.hypot(m.centre[0] - APEX[0], m.centre[1] - APEX[1]) > 5e-3   # the centroid is pulled off
    assert math.hypot(m.cone_axis.x_m - APEX[0], m.cone_axis.y_m - APEX[1]) < 1e-3
    for w in m.wedges:
        a = math.radians(w.azimuth_deg)
        truth = exact(np.linspace(a - math.pi / 24, a + math.pi / 24, 31)).mean()
        assert abs(w.angle_deg - truth) < 0.75, (w.azimuth_deg, w.angle_deg, truth)
    assert abs(m.cone_mean_deg - 32.62) < 0.3
    assert abs(m.level.angle_deg - equal_area_angle(exact)) < 0.3


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_pile(seed):
    # 1 mm position noise (half a median sphere radius): single wedges scatter, the means hold
    m = measure_repose_angle(*synthetic_pile(32.62, seed=seed, noise=1e-3))
    assert abs(m.cone_mean_deg - 32.62) < 0.6
    assert abs(m.level.angle_deg - 32.62) < 0.6
    m = measure_repose_angle(*synthetic_pile(32.62, seed=seed, noise=1e-3, lopsided_deg=8.0, lopsided_azimuth_deg=30))
    assert abs(m.cone_mean_deg - 32.62) < 0.6


def test_thick_toe_and_rounded_top():
    m = measure_repose_angle(*synthetic_pile(20.0, seed=7, base_radius_x=0.05, toe_height=5e-3))
    assert abs(m.cone_mean_deg - 20.0) < 0.5 and abs(m.level.angle_deg - 20.0) < 0.5
    for angle in (20.0, 40.0):
        m = measure_repose_angle(*synthetic_pile(angle, seed=1, dome_fraction=0.45))
        assert abs(m.cone_mean_deg - angle) < 0.5 and abs(m.level.angle_deg - angle) < 0.5


@pytest.mark.parametrize("seed", [0, 1])
def test_leaf_pile(seed):
    m = measure_repose_angle(*synthetic_leaf_pile(32.62, seed=seed))
    assert abs(m.cone_mean_deg - 32.62) < 0.5
    assert abs(m.level.angle_deg - 32.62) < 1.0   # leaf edges above the surface add area near the top


def test_a_standing_stack_has_no_repose_slope():
    """A cylinder of spheres with a flat top and vertical walls (a stack that stood after the lift):
    no flank anywhere. Every reading is NaN, each rejection with its reason; nothing is averaged in."""
    rng = np.random.default_rng(0)
    r = 1e-3
    g = np.arange(-0.04, 0.04, 2 * r)
    x, y, z = np.meshgrid(g, g, np.arange(r, 0.04, 2 * r))
    inside = np.hypot(x, y) <= 0.04
    pos = np.column_stack([x[inside], y[inside], z[inside]]) + rng.normal(0, 0.05e-3, (int(inside.sum()), 3))
    m = measure_repose_angle(pos, np.full(len(pos), r))
    for fit in (*m.sectors, *m.directions.values(), *m.wedges, m.level):
        assert math.isnan(fit.angle_deg) and fit.rejected, (fit.name, fit.angle_deg, fit.rejected)
    assert math.isnan(m.all_round_mean_deg) and math.isnan(m.cone_mean_deg) and math.isnan(m.angle_deg)
    assert any("rejected" in w for w in m.warnings)


def test_rejected_flanks_are_left_out_of_the_means():
    m = measure_repose_angle(*synthetic_leaf_pile(32.62, seed=1))
    rejected = [f for f in m.sectors if f.rejected]
    assert rejected, "this pile has sectors read from a few points on its flat top"
    accepted = [f.angle_deg for f in m.sectors if not f.rejected]
    assert m.all_round_mean_deg == pytest.approx(np.mean(accepted))
    assert all(math.isnan(f.angle_deg) for f in rejected)
    d = m.to_dict()
    assert d["n_rejected_sectors"] == len(rejected)
    assert all(s["rejected"] for s in d["sectors"] if s["angle_deg"] is None)


def test_plateau_and_scatter_are_rejected_with_their_reason():
    d = 4e-3
    s = np.arange(0.0, 0.08, d / 2)
    # a flat top at 50 mm with a short, shallow drop at its edge, then the plate: "+Y 16 deg, 5 pts"
    h = np.where(s < 0.03, 0.05, np.nan)
    h[10:17] = 0.0495 - math.tan(math.radians(16.0)) * (s[10:17] - s[10])
    fit = fit_direction("+y", 90.0, s, h, top_fraction=0.999, toe_height_m=0.008, max_gap_bins=2, min_points=5,
                        fit_method="theil-sen", segmented_trim=False, pile_height_m=0.05, min_r2=0.5,
                        min_span_fraction=0.25)
    assert math.isnan(fit.angle_deg) and fit.rejected.startswith("plateau")
    assert fit.fitted_angle_deg == pytest.approx(16.0, abs=0.5)
    assert flank_rejection(-0.6, 0.05, 20, (0.0, 0.05), 0.05, min_points=5, min_r2=0.5,
                           min_span_fraction=0.25).startswith("poor fit")
    assert flank_rejection(-0.6, 0.9, 4, (0.0, 0.05), 0.05, min_points=5, min_r2=0.5,
                           min_span_fraction=0.25).startswith("too few points")
    assert flank_rejection(0.1, 0.9, 20, (0.0, 0.05), 0.05, min_points=5, min_r2=0.5,
                           min_span_fraction=0.25).startswith("the profile rises")
    assert flank_rejection(-0.6, 0.9, 20, (0.0, 0.05), 0.05, min_points=5, min_r2=0.5,
                           min_span_fraction=0.25) is None


@pytest.mark.parametrize("kwargs, field", [({"min_r2": 1.5}, "min_r2"), ({"min_span_fraction": -0.1}, "min_span_fraction"),
                                           ({"n_wedges": 2}, "n_wedges"), ({"closing_radius": -1.0}, "closing_radius")])
def test_bad_options_name_the_field(kwargs, field):
    with pytest.raises(DemcalError) as info:
        measure_repose_angle(*synthetic_pile(32.62, seed=0), **kwargs)
    assert field in str(info.value)


def test_no_whole_surface_reading_on_request():
    m = measure_repose_angle(*synthetic_pile(32.62, seed=0), n_wedges=0)
    assert m.cone_axis is None and m.wedges == () and m.level is None
    assert m.to_dict()["angle_cone_deg"] is None
