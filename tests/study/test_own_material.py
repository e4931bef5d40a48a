"""Your own material end to end (docs/own-material.md): maize stalk on steel, calibrated by a whole
study on the inclined-plane rig (`rig = "inclined-plane"`) with `{particle}_{wall}_*` factor names.

Coulomb's law says where the calibration must land: a target sliding angle theta calls for a
maize-steel static friction of tan(theta)."""

from __future__ import annotations

import math

import pytest

from demcal.study.store import StudyStore

TARGET_DEG = 22.0


def maize_on_steel_study(lab_json: str) -> dict:
    return {
        "rig": {"kind": "inclined-plane", "tilt": {"start_angle_deg": 12.0, "rate_deg_s": 20.0}},
        "response": "sliding_angle_deg",
        "study": {"name": "maize-steel", "seed": 3, "particle_material": "maize", "wall_material": "steel"},
        # the particle's values from its lab sheets (demcal lab ... --json), the wall's typed in
        "materials": {"maize": {"lab_result": lab_json},
                      "steel": {"density_kg_m3": 7850.0, "shear_modulus_pa": 7.9e10, "poisson_ratio": 0.3}},
        "target": {"angle_deg": TARGET_DEG},
        "factors": [{"name": "maize_steel_static_friction", "low": 0.25, "high": 0.6},
                    {"name": "maize_steel_restitution", "low": 0.2, "high": 0.6},
                    {"name": "maize_steel_rolling_friction", "low": 0.0, "high": 0.05}],
        "screening": {"runs": 8, "selection": "top_k", "top_k": 2},
        "strategy": {"name": "surrogate", "max_runs": 24, "batch": 2},
        "verification": {"test": "equivalence", "margin_deg": 0.5, "runs": 3, "max_runs": 4},
    }


@pytest.mark.timeout(600)
def test_a_maize_on_steel_study_calibrates_to_coulombs_friction(tmp_path):
    from demcal.study.config import parse_study_config
    from demcal.study.context import effective_rig
    from demcal.study.study import run_study

    lab = tmp_path / "maize-lab.json"  # what `demcal lab properties ... --json` writes (values as {mean, sd, n})
    lab.write_text('{"density_kg_m3": {"mean": 1050.0, "sd": 20.0, "n": 5}, '
                   '"shear_modulus_pa": {"mean": 4.0e6, "sd": 3e5, "n": 5}, "poisson_ratio": 0.35}')
    cfg = parse_study_config(maize_on_steel_study(str(lab)), base_dir=tmp_path)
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

    data = maize_on_steel_study("unused.json")
    data["materials"]["maize"] = {"density_kg_m3": 1050.0, "shear_modulus_pa": 4e6, "poisson_ratio": 0.35}
    data["factors"][0]["name"] = "tea_pvc_static_friction"
    with pytest.raises(DemcalError) as err:
        parse_study_config(data, base_dir=tmp_path)
    assert err.value.field.startswith("factors[tea_pvc_static_friction]") and "maize_steel_static_friction" in str(err.value)
    data = maize_on_steel_study("unused.json")
    data["materials"]["maize"] = {"density_kg_m3": 1050.0, "shear_modulus_pa": 4e6, "poisson_ratio": 0.35}
    data["rig"]["kind"] = "drum"
    with pytest.raises(DemcalError, match="no rig named 'drum'") as err:
        parse_study_config(data, base_dir=tmp_path)
    assert err.value.field == "rig.kind"
    data["rig"]["kind"] = "inclined-plane"
    data["response"] = "angle_all_round_deg"
    with pytest.raises(DemcalError, match="unknown response") as err:
        parse_study_config(data, base_dir=tmp_path)
    assert err.value.field == "response"
