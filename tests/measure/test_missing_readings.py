"""A NaN reading always says why (issue 13): ReposeMeasurement.missing_readings, printed by
`demcal measure repose` and `demcal repose` beside the measurement's warnings."""

import numpy as np
import pytest
from typer.testing import CliRunner

from demcal.measure import measure_repose_angle
from measure_synthetic import synthetic_pile


@pytest.fixture(scope="module")
def pile():
    return synthetic_pile(32.62, seed=0)


def test_a_good_pile_misses_nothing(pile):
    assert measure_repose_angle(*pile).missing_readings() == {}


def test_every_nan_reading_names_its_rejected_flanks(pile):
    # an R^2 bar no real envelope clears: every flank, sector and wedge is rejected as a poor fit
    m = measure_repose_angle(*pile, min_r2=0.99999)
    assert np.isnan(m.angle_deg) and np.isnan(m.all_round_mean_deg)
    why = m.missing_readings()
    assert set(why) == {"angle_deg", "angle_all_round_deg", "angle_cone_deg"}
    assert "+X: poor fit: R^2" in why["angle_deg"] and "+Y: poor fit" in why["angle_deg"]
    assert why["angle_all_round_deg"].startswith(f"all {len(m.sectors)} sectors rejected")
    assert "wedges rejected" in why["angle_cone_deg"]


def test_the_rig_cli_prints_warnings_and_reasons(pile):
    from demcal.rigs.cli import measurement_notes
    from demcal.rigs.repose import ReposeResult

    good, bad = measure_repose_angle(*pile), measure_repose_angle(*pile, min_r2=0.99999)
    base = dict(angle_deg=float("nan"), n_particles=1, n_bodies=1, wall_time_s=0.0, simulated_time_s=0.0,
                phase_times={}, phase_wall_times={}, final_positions=pile[0], final_radii=pile[1],
                final_body_ids=np.zeros(len(pile[1]), int), seed=0, dt=1e-5, step_count=0,
                generated_mass_kg=0.0, lost_spheres=0, intact_bonds=0, broken_bonds=0, parameters={},
                config_name="t", device="cpu")
    one = measurement_notes(ReposeResult(measurement=bad, **base))
    assert any(line.startswith("  no angle_deg: +X: poor fit") for line in one)
    assert sum(line.startswith("  warning: ") for line in one) == len(bad.warnings) > 0
    two = measurement_notes(ReposeResult(measurement=good, pile_measurements=(good, bad), **base))
    assert all("pile 2: " in line for line in two) and any("no angle_deg: pile 2: +X" in line for line in two)


def test_the_measure_cli_prints_the_reason(tmp_path, pile, monkeypatch):
    import demcal.measure.repose as repose
    from demcal.cli import app

    positions, radii = pile
    path = tmp_path / "pile.csv"
    np.savetxt(path, np.column_stack([positions, radii]), delimiter=",", header="x,y,z,radius", comments="")
    strict = repose.measure_repose_angle
    monkeypatch.setattr(repose, "measure_repose_angle", lambda *a, **k: strict(*a, **k, min_r2=0.99999))
    out = CliRunner().invoke(app, ["measure", "repose", str(path)])
    assert out.exit_code == 0, out.output
    assert "repose angle n/a" in out.output and "no angle_deg: +X: poor fit" in out.output
    assert "warning: +x (azimuth 0 deg) rejected" in out.output
