"""Your own material end to end (docs/own-material.md): maize stalk on steel, calibrated by a whole
study on the inclined-plane rig (`rig = "inclined-plane"`) with `{particle}_{wall}_*` factor names.

Coulomb's law says where the calibration must land: a target sliding angle theta calls for a
maize-steel static friction of tan(theta)."""

from __future__ import annotations

import math
import tomllib
from pathlib import Path

import pytest

from demcal.study.store import StudyStore

TARGET_DEG = 22.0  # examples/maize-steel.toml's target


ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "maize-steel.toml"


def maize_on_steel_study() -> dict:
    """The shipped example (examples/maize-steel.toml) as a dict."""
    return tomllib.loads(EXAMPLE.read_text())


@pytest.mark.timeout(600)
def test_a_maize_on_steel_study_calibrates_to_coulombs_friction(tmp_path):
    from demcal.study.context import effective_rig
    from demcal.study.study import run_study

    from demcal.study.config import load_study_config

    cfg = load_study_config(EXAMPLE)  # its lab_result file (examples/maize-lab.json) holds the maize values
    rig = effective_rig(cfg)
    # the study's names and values reach the rig's material roles
    assert rig["materials"]["particle"] == {"name": "maize", "density": 1050.0, "shear_modulus": 4.0e6,
                                            "poisson_ratio": 0.35}
    assert rig["materials"]["wall"]["name"] == "steel" and rig["materials"]["wall"]["density"] == 7850.0

    result = run_study(cfg, tmp_path / "study", inline=True)
    assert "maize_steel_static_friction" in result.significant
    mu = result.calibrated["maize_steel_static_friction"]
    # tan(22 deg) = 0.404; the placement margin is a quarter degree of angle (d tan / d theta ~ 0.02 per 1.0 deg)
    assert mu == pytest.approx(math.tan(math.radians(TARGET_DEG)), abs=0.01)
    assert result.verified
    with StudyStore(tmp_path / "study") as store:
        runs = [r for r in store.runs() if r.status == "finished"]
    assert runs and all(r.result["rig"] == "inclined-plane" and r.result["response"] == "sliding_angle_deg"
                        for r in runs)
    assert all(set(r.result["parameters"]) >= {"maize_steel_static_friction"} for r in runs)
    assert all(r.result["angle_deg"] == r.result["response_value"] == r.result["sliding_angle_deg"] for r in runs)


def test_factor_names_follow_the_materials(tmp_path):
    from demcal.errors import DemcalError
    from demcal.study.config import parse_study_config

    data = maize_on_steel_study()
    data["factors"][0]["name"] = "tea_pvc_static_friction"
    with pytest.raises(DemcalError) as err:
        parse_study_config(data, base_dir=EXAMPLE.parent)
    assert err.value.field.startswith("factors[tea_pvc_static_friction]") and "maize_steel_static_friction" in str(err.value)
    data = maize_on_steel_study()
    data["rig"]["kind"] = "drum"
    with pytest.raises(DemcalError, match="no rig named 'drum'") as err:
        parse_study_config(data, base_dir=EXAMPLE.parent)
    assert err.value.field == "rig.kind"
    data["rig"]["kind"] = "inclined-plane"
    data["response"] = "angle_all_round_deg"
    with pytest.raises(DemcalError, match="unknown response") as err:
        parse_study_config(data, base_dir=EXAMPLE.parent)
    assert err.value.field == "response"
