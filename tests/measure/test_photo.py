"""Repose angle from synthetic side 'photos' of known flank angles."""

import numpy as np
import pytest
from skimage.io import imsave

from demcal.errors import DemcalError
from demcal.measure import measure_repose_photo
from measure_synthetic import synthetic_photo

TOL_DEG = 0.5


@pytest.mark.parametrize("angle", [20.0, 32.62, 40.0])
@pytest.mark.parametrize("pile_dark", [True, False])
def test_cone_photo_both_polarities(angle, pile_dark):
    img = synthetic_photo(angle, seed=1, pile_dark=pile_dark, edge_roughness_px=1.0, blur_sigma=1.5)
    m = measure_repose_photo(img)
    assert m.pile_is_dark is pile_dark
    assert abs(m.angle_left_deg - angle) < TOL_DEG
    assert abs(m.angle_right_deg - angle) < TOL_DEG
    assert abs(m.angle_deg - angle) < TOL_DEG
    assert m.left.r2 > 0.99 and m.right.r2 > 0.99


def test_asymmetric_flanks_and_plate_band_from_png(tmp_path):
    img = synthetic_photo(30.0, 36.0, seed=2, plate_band=True, pile_dark=False)
    path = tmp_path / "pile.png"
    imsave(path, np.dstack([img, img, img]))   # an RGB photo file
    m = measure_repose_photo(path)
    assert abs(m.angle_left_deg - 30.0) < TOL_DEG
    assert abs(m.angle_right_deg - 36.0) < TOL_DEG
    # the plate band's top edge (row 430 in the rendering) is the base, not the image bottom
    assert abs(m.base_row_px - 430.0) < 2.0


def test_scale_only_converts_sizes():
    img = synthetic_photo(32.62, seed=3)
    plain = measure_repose_photo(img)
    scaled = measure_repose_photo(img, metres_per_pixel=2e-4)
    assert scaled.angle_deg == pytest.approx(plain.angle_deg)
    assert scaled.pile_height_m == pytest.approx(plain.pile_height_px * 2e-4)
    # apex 0.8 x tan(32.62 deg) x 330 px high in the rendering
    assert plain.pile_height_px == pytest.approx(0.8 * np.tan(np.radians(32.62)) * 330, abs=2.0)


def test_unreadable_file(tmp_path):
    bad = tmp_path / "photo.png"
    bad.write_text("not an image")
    with pytest.raises(DemcalError, match="cannot read"):
        measure_repose_photo(bad)
    with pytest.raises(DemcalError, match="no such file"):
        measure_repose_photo(tmp_path / "missing.png")


def test_no_pile_in_noise_or_blank():
    rng = np.random.default_rng(0)
    with pytest.raises(DemcalError, match="no pile"):
        measure_repose_photo(rng.integers(0, 255, (200, 300)).astype(np.uint8))
    with pytest.raises(DemcalError, match="no pile"):
        measure_repose_photo(np.full((200, 300), 128, dtype=np.uint8))


@pytest.mark.parametrize("sigma", [0.0, 1.0, 2.0, 4.0, 8.0])
@pytest.mark.parametrize("shape", [(240, 320), (600, 800)])
def test_noise_images_are_never_measured(shape, sigma):
    """Noise (smoothed or not) segments into blobs that gave flank angles of 13-67 deg; a blob is
    not a heap on a plate (the area under its top edge is far from solid), so no angle."""
    from scipy.ndimage import gaussian_filter

    for seed in range(4):
        img = np.random.default_rng(seed).random(shape)
        if sigma:
            img = gaussian_filter(img, sigma)
        with pytest.raises(DemcalError, match="no pile found"):
            measure_repose_photo(img)


def test_rough_piles_stay_solid_and_a_missing_flank_says_why():
    for rough in (0.0, 3.0, 6.0):
        m = measure_repose_photo(synthetic_photo(32.62, seed=1, edge_roughness_px=rough))
        assert m.solid_fraction > 0.95 and m.warnings == ()
    # a pile cut by the image's left border: the left flank has too few points, and says so
    img = synthetic_photo(32.62, seed=1, centre_col=40.0)
    m = measure_repose_photo(img)
    assert not np.isfinite(m.angle_left_deg) and any("left flank: no angle" in w for w in m.warnings)
