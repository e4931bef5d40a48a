"""The whole pipeline on a tiny REAL DEM preset (demcal.rigs.repose, `repose-tiny`): every stage's
table in the store and the report, pile pictures from the rig."""

from __future__ import annotations

import math

import pytest

from demcal.study.store import StudyStore

repose = pytest.importorskip("demcal.rigs.repose")

# Table 2 ranges, rolling friction from 0.1: plain spheres with little rolling friction spread
# into a layer too flat to measure
FACTORS = [("tea_tea_static_friction", 0.8, 1.0), ("tea_tea_rolling_friction", 0.1, 0.2),
           ("tea_pvc_static_friction", 0.6, 0.8)]


@pytest.mark.slow
@pytest.mark.timeout(900)
def test_whole_pipeline_on_the_tiny_dem_preset(tmp_path):
    from demcal.report import build_report
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    # 8 PB + 3 ascent + 13 BBD (1 centre point) + 3 verification runs of a ~200-sphere repose test
    cfg = parse_study_config({
        # the tiny preset (~600 spheres), a looser rest criterion and 30 % of the Rayleigh step:
        # 20-30 s per run on one loaded core
        "rig": {"base": "repose-tiny", "phases": {"kinetic_energy_per_mass": 5e-4},
                "solver": {"rayleigh_fraction": 0.3}},
        "study": {"name": "tiny-dem", "seed": 5},
        "materials": {"tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
                      "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45}},
        "target": {"angle_deg": 18.0},
        # the whole-surface reading: the paper's +X/+Y flanks of a ~4-diameter pile are often rejected
        # as plateaus (NaN), and a screening short of runs cannot be fitted
        "response": "angle_cone_deg",
        "factors": [{"name": n, "low": lo, "high": hi} for n, lo, hi in FACTORS],
        "screening": {"runs": 8, "selection": "top_k", "top_k": 3},
        "steepest_ascent": {"steps": 3, "max_extra_steps": 1},
        "box_behnken": {"center_points": 1},
        "verification": {"runs": 3},
        # a pile the measurement cannot fit (NaN angle) is a failed run; go on with the others
        "execution": {"on_failure": "continue", "max_retries": 0},
    })
    study_dir = tmp_path / "study"
    result = run_study(cfg, study_dir, workers=2, report=False)
    report = build_report(study_dir)
    with StudyStore(study_dir) as store:
        stages = {s["name"]: s for s in store.stages()}
        runs = store.runs()
    assert list(stages) == ["screening", "steepest_ascent", "box_behnken", "optimum", "verification"]
    assert len(stages["screening"]["runs"]) == 8 and len(stages["box_behnken"]["runs"]) == 13
    finished = [run for run in runs if run.status == "finished"]
    assert len(finished) >= 0.8 * len(runs)
    for run in finished:
        assert math.isfinite(run.result["angle_deg"])
        assert 0 < run.result["angle_deg"] < 90 and run.result["n_particles"] > 50
        assert run.result["parameters"]["tea_tea_static_friction"] == pytest.approx(run.params["tea_tea_static_friction"])
        assert run.engine_version.startswith("demcal")
    assert len(result.calibrated) == 3 and len(result.verification["values_deg"]) >= 2
    html = report.read_text()
    for caption in ("as Table 6", "as Table 7", "as Table 9", "as Table 10", "Verification runs"):
        assert caption in html
    # the rig's pile pictures (side view with the fitted lines, height map) reach the report
    assert all(run.result.get("pictures") for run in finished)
    assert "Pile pictures" in html and ".png" in html.split("Pile pictures")[1]
