"""The inclined-plane rig against Coulomb's law: a block that cannot roll slides at tan(theta) = mu_s."""

from __future__ import annotations

import math

import pytest

from demcal.errors import DemcalError
from demcal.rigs.inclined_plane import clump_body
from demcal.rigs.registry import get_rig


def _run(mu: float, **overrides):
    rig = get_rig("inclined-plane")
    # start 5 deg below the expected angle: the tilt to it is what the test is about
    start = max(0.0, math.degrees(math.atan(mu)) - 5.0)
    cfg = rig.load_config(None, {"tea_pvc_static_friction": mu, "tilt.start_angle_deg": start, **overrides})
    return rig.run(cfg, seed=0)


@pytest.mark.parametrize("mu", [0.2, 0.45, 0.8])
def test_sliding_angle_follows_the_static_friction(mu):
    result = _run(mu)
    theta = result.value("sliding_angle_deg")
    # Coulomb: tan(theta_s) = mu_s (within 1 %: the Mindlin spring's creep and the step in gravity)
    assert math.tan(math.radians(theta)) == pytest.approx(mu, rel=0.01)
    assert result.value("tan_sliding_angle") == pytest.approx(math.tan(math.radians(theta)))
    # the angle seen at the threshold lags the onset, by the cubic sliding law's delay (~1 deg at 10 deg/s)
    detected = result.value("detected_angle_deg")
    assert theta < detected < theta + 2.0
    assert result.parameters["tea_pvc_static_friction"] == mu
    assert result.responses["sliding_angle_deg"].unit == "deg"


def test_onset_does_not_depend_on_the_tilt_rate_while_the_reading_does():
    slow, fast = _run(0.5, **{"tilt.rate_deg_s": 4.0}), _run(0.5, **{"tilt.rate_deg_s": 20.0})
    lag_slow = slow.value("detected_angle_deg") - slow.value("sliding_angle_deg")
    lag_fast = fast.value("detected_angle_deg") - fast.value("sliding_angle_deg")
    # lag = omega^(2/3) (6 s / g)^(1/3): 5x the rate, 5^(2/3) = 2.9x the lag
    assert lag_fast / lag_slow == pytest.approx(5.0 ** (2.0 / 3.0), rel=0.25)
    assert slow.value("sliding_angle_deg") == pytest.approx(fast.value("sliding_angle_deg"), abs=0.3)


def test_several_bodies_and_other_material_names():
    rig = get_rig("inclined-plane")
    cfg = rig.load_config({"materials": {"particle": {"name": "maize", "density": 1100.0, "shear_modulus": 5e6,
                                                      "poisson_ratio": 0.3},
                                         "wall": {"name": "steel", "density": 7850.0, "shear_modulus": 7.9e10,
                                                  "poisson_ratio": 0.3}},
                           "body": {"count": 3, "spheres": 4}, "tilt": {"start_angle_deg": 15.0}},
                          overrides={"maize_steel_static_friction": 0.35})
    assert "maize_steel_static_friction" in rig.parameter_names(cfg)
    result = rig.run(cfg, seed=1)
    assert result.parameters["maize_steel_static_friction"] == 0.35
    assert math.tan(math.radians(result.value("sliding_angle_deg"))) == pytest.approx(0.35, rel=0.01)
    assert len(result.record["sliding_angles_deg"]) == 3 and result.record["sliding_angle_sd_deg"] < 0.5


def test_a_body_that_cannot_slide_says_why_and_bad_input_names_the_field():
    result = _run(0.3, **{"tilt.start_angle_deg": 0.0, "tilt.max_angle_deg": 10.0})
    assert math.isnan(result.value("sliding_angle_deg"))
    assert "did not slide" in result.record["why_no_angle"]
    rig = get_rig("inclined-plane")
    with pytest.raises(DemcalError) as err:
        rig.load_config(None, {"tea_steel_static_friction": 0.3})
    assert err.value.field == "tea_steel_static_friction" and "tea_pvc_static_friction" in str(err.value)
    with pytest.raises(DemcalError) as err:
        rig.load_config({"tilt": {"rate_deg_s": 500}})
    assert err.value.field == "tilt.rate_deg_s" and "90" in str(err.value)


def test_clump_neighbours_touch():
    centres, radii, bonds = clump_body(3, 0.005)
    gaps = [math.dist(centres[i], centres[j]) for i, j in bonds]
    assert gaps == pytest.approx([0.01] * 3)  # neighbours touch: centre distance 2 r


def test_a_template_radius_much_wider_than_the_leaf_names_the_rigs_own_field():
    from demcal.errors import DemcalError
    from demcal.rigs.inclined_plane import body_geometry, config_from_dict

    cfg = config_from_dict({}, {"body.kind": "template", "body.template_sphere_radius_mm": 20})
    with pytest.raises(DemcalError) as err:
        body_geometry(cfg)
    assert err.value.field == "body.template_sphere_radius_mm"
    assert "more than twice the one_bud_one_leaf's width 13.8 mm" in str(err.value)
