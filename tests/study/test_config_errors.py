"""Bad study configs: one clear error line naming the field, exit 2, before any simulation starts."""

from __future__ import annotations

import pytest

from demcal.errors import DemcalError
from demcal.study.config import parse_study_config
from study_helpers import TABLE2, calibrate_error_line, study_dict


def factors_with(which: str, **change) -> list[dict]:
    rows = [{"name": n, "low": lo, "high": hi} for n, lo, hi in TABLE2]
    for row in rows:
        if row["name"] == which:
            row.update(change)
    return rows


BAD = {
    "unknown factor": (study_dict(factors=factors_with("tea_tea_static_friction", name="tea_tea_friction")),
                       "factors[tea_tea_friction].name", "unknown factor 'tea_tea_friction'"),
    "range low > high": (study_dict(factors=factors_with("tea_pvc_static_friction", low=0.8, high=0.6)),
                         "factors[tea_pvc_static_friction]", "low 0.8 >= high 0.6"),
    "missing target": ({k: v for k, v in study_dict().items() if k != "target"}, "target", "angle_deg"),
    "unknown template": (study_dict(templates=[{"name": "two_buds", "mass_rate_kg_s": 0.01}]),
                         "templates[two_buds].name", "unknown template 'two_buds'"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_config_gives_one_error_line_and_exit_2(case, tmp_path, monkeypatch, capsys):
    data, field, text = BAD[case]
    line = calibrate_error_line(data, tmp_path, monkeypatch, capsys)
    assert line.startswith("error: ") and field in line and text in line, line


@pytest.mark.parametrize("change, field", [
    ({"screening": {"alpha": 1.5}}, "screening.alpha"),
    ({"screening": {"runs": 10}}, "screening.runs"),
    ({"screening": {"min_significant": 7}}, "screening.min_significant"),
    ({"screening": {"min_significant": 3, "max_significant": 2}}, "screening.max_significant"),
    ({"screening": {"significant": ["tea_tea_static_friction"]}}, "screening.significant"),
    ({"screening": {"top_k": 1}}, "screening.top_k"),
    ({"steepest_ascent": {"step_sizes": {"tea_tea_static_friction": -0.05}}}, "steepest_ascent.step_sizes"),
    ({"steepest_ascent": {"path": {"tea_tea_static_friction": [0.8, 0.9]}}}, "steepest_ascent"),
    ({"box_behnken": {"levels": {"tea_pvc_restitution_x": [0.1, 0.2]}}}, "box_behnken.levels.tea_pvc_restitution_x"),
    ({"verification": {"runs": 1}}, "verification.runs"),
    ({"target": {"angle_deg": 95.0}}, "target.angle_deg"),
    ({"runner": "nosuchmodule_xyz:run"}, "runner"),
    ({"runner": "demcal.study.runners:nope"}, "runner"),
    ({"runner": "demcal.study.runners:repose_runner", "rig": "repose-tiny",
      "runner_options": {"response": "angle_z_deg"}}, "runner_options.response"),
    ({"study": {"seeed": 1}}, "study.seeed"),
    ({"materials": {"tea": {"density_kg_m3": -1.0, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4}}},
     "materials.tea.density_kg_m3"),
    ({"factors": factors_with("tea_tea_restitution", low=0.01, high=1.5)}, "factors[tea_tea_restitution]"),
])
def test_every_error_names_its_dotted_field(change, field):
    with pytest.raises(DemcalError) as info:
        parse_study_config(study_dict(**change))
    assert str(info.value).startswith(field + ":"), str(info.value)
    assert ";" in str(info.value)  # message; fix


def test_a_key_after_a_table_header_is_explained(tmp_path):
    from demcal.study.config import load_study_config

    text = "[target]\nangle_deg = 32.62\n[[factors]]\nname='tea_tea_static_friction'\nlow=0.8\nhigh=1.0\nrunner = 'x:y'\n"
    (tmp_path / "c.toml").write_text(text)
    with pytest.raises(DemcalError, match="move it above the first"):
        load_study_config(tmp_path / "c.toml")


def test_missing_rig_for_the_default_runner():
    data = study_dict()
    data.pop("runner")
    with pytest.raises(DemcalError, match="^rig: missing"):
        parse_study_config(data)


def test_the_repose_runner_returns_the_configured_response(monkeypatch):
    """angle_deg carries the chosen measurement; the paper's +X/+Y mean stays as angle_xy_deg;
    an unmeasurable response comes back as NaN (recorded as a failed run, never as a number)."""
    import math

    from demcal.rigs import repose
    from demcal.study.runners import repose_runner

    class FakeResult:  # a ReposeResult's fields that the rig contract reads
        angle_deg = 31.0
        parameters = {"tea_tea_static_friction": 0.9}
        n_particles = n_bodies = step_count = lost_spheres = intact_bonds = broken_bonds = 0
        wall_time_s = simulated_time_s = dt = 0.0
        files: dict = {}

        def __init__(self, all_round):
            self.all_round = all_round

        def to_dict(self):
            return {"angle_deg": 31.0, "angle_x_deg": 30.0, "angle_y_deg": 32.0,
                    "angle_all_round_deg": self.all_round, "angle_cone_deg": 29.25, "angle_level_deg": 30.5}

    rig = repose.load_repose_config("repose-tiny")
    monkeypatch.setattr(repose, "load_repose_config", lambda *a, **k: rig)
    monkeypatch.setattr(repose, "run_repose_test", lambda *a, **k: FakeResult(28.5))
    out = repose_runner({}, 0, None, rig="repose-tiny", response="angle_all_round_deg")
    assert out["angle_deg"] == 28.5 and out["angle_xy_deg"] == 31.0 and out["response"] == "angle_all_round_deg"
    assert repose_runner({}, 0, None, rig="repose-tiny")["angle_deg"] == 31.0
    # the whole-surface readings (the quick preset's quietest: docs/repose.md)
    assert repose_runner({}, 0, None, rig="repose-tiny", response="angle_cone_deg")["angle_deg"] == 29.25
    assert repose_runner({}, 0, None, rig="repose-tiny", response="angle_level_deg")["angle_deg"] == 30.5
    monkeypatch.setattr(repose, "run_repose_test", lambda *a, **k: FakeResult(None))
    assert math.isnan(repose_runner({}, 0, None, rig="repose-tiny", response="angle_all_round_deg")["angle_deg"])
    with pytest.raises(DemcalError, match="^runner_options.response: unknown response"):
        repose_runner({}, 0, None, rig="repose-tiny", response="angle_z_deg")


def test_a_screening_without_a_residual_degree_of_freedom_is_refused_before_any_run():
    # 3 factors in 4 runs: the mean and 3 effects use all 4, no p-value can be computed
    three = [{"name": n, "low": lo, "high": hi} for n, lo, hi in TABLE2[:3]]
    with pytest.raises(DemcalError, match=r"screening.runs: .*at least 5 for 3 factors.*set 8"):
        parse_study_config(study_dict(factors=three, screening={"runs": 4, "selection": "top_k", "top_k": 2}))
    assert parse_study_config(study_dict(factors=three, screening={"runs": 8, "selection": "top_k", "top_k": 2}))
