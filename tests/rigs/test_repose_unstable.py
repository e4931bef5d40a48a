"""A run that blows up is run again from the start at a smaller step (solver.unstable_retries)."""

import pytest

import demcal.rigs.repose as repose
from demcal.errors import DemcalError, DemcalWarning
from demcal.rigs.repose import UNSTABLE_STEP_FACTOR, load_repose_config, run_repose_test


def _blow_up(dt):
    err = DemcalError("the run became unstable at t = 0.2 s: a sphere reached 3e+03 m/s", field="dt")
    err.dt_s = dt
    return err


@pytest.fixture
def attempts(monkeypatch):
    """_run_repose_once replaced: blows up while the step is above 0.6 x the first, records each step."""
    seen = []

    def fake(cfg, seed, out_dir, progress):
        dt = cfg.solver.dt or 1e-4
        seen.append(dt)
        if dt > 0.6e-4:
            raise _blow_up(dt)
        return repose.ReposeResult(measurement=None, angle_deg=33.0, n_particles=1, n_bodies=1, wall_time_s=0.0,
                                   simulated_time_s=0.0, phase_times={}, phase_wall_times={}, final_positions=None,
                                   final_radii=None, final_body_ids=None, seed=seed, dt=dt, step_count=0,
                                   generated_mass_kg=0.0, lost_spheres=0, intact_bonds=0, broken_bonds=0,
                                   parameters={}, config_name=cfg.name, device="cpu", files={})

    monkeypatch.setattr(repose, "_run_repose_once", fake)
    return seen


def test_a_blow_up_is_rerun_at_a_smaller_step_with_a_warning(attempts):
    cfg = load_repose_config("repose-tiny")
    with pytest.warns(DemcalWarning, match="running it again from the start"):
        res = run_repose_test(cfg, seed=3)
    assert attempts == pytest.approx([1e-4, UNSTABLE_STEP_FACTOR * 1e-4, UNSTABLE_STEP_FACTOR**2 * 1e-4])
    assert [r["dt_s"] for r in res.unstable_reruns] == pytest.approx(attempts[:2])
    assert res.dt == pytest.approx(attempts[-1]) and res.to_dict()["unstable_reruns"][0]["dt_s"] == 1e-4


def test_retries_are_bounded_and_can_be_switched_off(attempts):
    cfg = load_repose_config("repose-tiny", overrides={"solver.unstable_retries": 1})
    with pytest.warns(DemcalWarning), pytest.raises(DemcalError, match="also at the larger steps"):
        run_repose_test(cfg, seed=3)
    assert len(attempts) == 2
    attempts.clear()
    off = load_repose_config("repose-tiny", overrides={"solver.unstable_retries": 0})
    with pytest.raises(DemcalError, match="became unstable"):
        run_repose_test(off, seed=3)
    assert len(attempts) == 1


def test_other_errors_are_not_rerun(monkeypatch):
    calls = []

    def fake(cfg, seed, out_dir, progress):
        calls.append(1)
        raise DemcalError("the pile did not come to rest within 2 s", field="phases.rest_time_limit_s")

    monkeypatch.setattr(repose, "_run_repose_once", fake)
    with pytest.raises(DemcalError, match="rest"):
        run_repose_test(load_repose_config("repose-tiny"), seed=0)
    assert calls == [1]

