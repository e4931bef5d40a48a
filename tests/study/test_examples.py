"""The shipped study configs are valid; the default study ships as package data."""

from __future__ import annotations

from pathlib import Path

import pytest

from demcal.study.cli import default_study_path
from demcal.study.config import load_study_config

ROOT = Path(__file__).resolve().parents[2]


def test_default_study_is_the_examples_file():
    # one source: examples/tea-quick.toml is a link to the package data, not a copy
    packaged = default_study_path()
    assert packaged.is_file()
    example = ROOT / "examples" / "tea-quick.toml"
    assert example.is_symlink() and example.resolve() == packaged.resolve()


TABLE2 = {"tea_tea_restitution": (0.01, 0.09), "tea_tea_static_friction": (0.8, 1.0),
          "tea_tea_rolling_friction": (0.01, 0.2), "tea_pvc_restitution": (0.01, 0.2),
          "tea_pvc_static_friction": (0.6, 0.8), "tea_pvc_rolling_friction": (0.01, 0.05)}


@pytest.mark.parametrize("name", ["tea-quick.toml", "tea-paper.toml"])
def test_examples_parse_with_the_papers_factors(name):
    cfg = load_study_config(ROOT / "examples" / name)
    ranges = {f.name: (f.low, f.high) for f in cfg.factors}
    assert [cfg.factor_code(f.name) for f in cfg.factors] == ["X1", "X2", "X3", "X4", "X5", "X6"]
    if name == "tea-paper.toml":
        assert ranges == TABLE2
    else:
        # the coarse quick model keeps Table 2's restitutions and tea-PVC rolling friction and moves
        # the three frictions down so that its ranges bracket the physical angle (docs/study.md)
        assert {k: ranges[k] for k in ("tea_tea_restitution", "tea_pvc_restitution", "tea_pvc_rolling_friction")} == {
            k: TABLE2[k] for k in ("tea_tea_restitution", "tea_pvc_restitution", "tea_pvc_rolling_friction")}
        assert ranges["tea_tea_static_friction"] == (0.3, 0.9) and ranges["tea_tea_rolling_friction"] == (0.005, 0.05)
        assert ranges["tea_pvc_static_friction"] == (0.3, 0.7)
        # the whole-surface reading of the 4-pile quick preset: the quietest (seed sd 2.3-2.4 deg, docs/repose.md)
        assert cfg.runner_options == {"response": "angle_cone_deg"}
    assert cfg.target.value_deg == 32.62
    assert (cfg.screening.runs, cfg.verification.runs) == (12, 5)
    if name == "tea-paper.toml":  # the paper's chain and its t-test
        assert cfg.strategy_name == "paper" and cfg.verification_test == "t-test"
        assert (cfg.steepest_ascent.steps, cfg.box_behnken.center_points) == (5, 5)
    else:  # the default: the surrogate, verified by an equivalence test within +-2 deg (never wider)
        assert cfg.strategy_name == "surrogate" and cfg.verification_test == "equivalence"
        assert cfg.margin_deg == 2.0 and cfg.strategy_options.batch == 2
        assert cfg.strategy_options.max_runs >= 60 and cfg.verification_max_runs <= cfg.strategy_options.max_runs


def test_paper_study_rig_is_the_papers_setup():
    from demcal.study.study import effective_rig

    rig = effective_rig(load_study_config(ROOT / "examples" / "tea-paper.toml"))
    assert rig["particles"]["sphere_radius_mm"] == 0.25 and rig["particles"]["total_mass_g"] == 55.0
    assert [(t["name"], t["mass_rate"]) for t in rig["particles"]["templates"]] == [
        ("single_bud", 0.002), ("one_bud_one_leaf", 0.018), ("one_bud_two_leaves", 0.035)]
    assert rig["rig"]["cylinder_inner_diameter_mm"] == 100.0 and rig["rig"]["lift_speed"] == 0.2
    assert rig["materials"]["tea"]["shear_modulus"] == 3.3e6


def test_inline_rig_on_top_of_a_preset():
    from demcal.study.config import parse_study_config
    from demcal.study.study import effective_rig
    from study_helpers import study_dict

    data = study_dict(rig={"base": "repose-tiny", "rig": {"lift_speed": 0.1}})
    data.pop("runner")
    rig = effective_rig(parse_study_config(data))
    from demcal.rigs.repose_config import load_repose_config

    tiny = load_repose_config("repose-tiny")
    assert rig["rig"]["lift_speed"] == 0.1
    assert rig["rig"]["cylinder_inner_diameter_mm"] == tiny.rig.cylinder_inner_diameter_mm  # from the preset
    assert rig["particles"] == tiny.to_toml_dict()["particles"]
    assert rig["materials"]["tea"]["shear_modulus"] == 3.3e6  # the study's materials win


def test_a_bad_rig_key_is_a_rig_error_before_anything_starts(tmp_path):
    from demcal.errors import DemcalError
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study
    from study_helpers import study_dict

    data = study_dict(rig={"base": "repose-tiny", "rig": {"lift_sped": 0.1}})
    data.pop("runner")
    with pytest.raises(DemcalError, match=r"^rig\.rig\.lift_sped"):
        run_study(parse_study_config(data), tmp_path / "s")
    assert not (tmp_path / "s").exists()
