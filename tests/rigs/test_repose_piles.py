"""Several independent piles in one run (rig.n_piles), on the tiny preset.

Checked from outside: every pile gets the configured mass, the piles do not mix (each plate
square holds its own pile), the first pile of a two-pile run is a different random draw
from the second, the run's readings are the means over its piles, and the one-pile run is
what rig.n_piles = 1 was before (the first pile uses the run's own seed).
"""

import math

import numpy as np
import pytest

from demcal.rigs.repose import load_repose_config, pile_offsets, pile_seed, run_repose_test

pytest.importorskip("demcal.dem.simulation")


@pytest.fixture(scope="module")
def two_piles(tmp_path_factory):
    out = tmp_path_factory.mktemp("piles")
    cfg = load_repose_config("repose-tiny", {"rig.n_piles": 2})
    return cfg, run_repose_test(cfg, seed=1, out_dir=out), out


def test_two_piles_each_get_their_mass_and_stay_apart(two_piles):
    cfg, res, _ = two_piles
    assert len(res.pile_measurements) == 2
    offsets = pile_offsets(cfg)
    assert offsets[1, 0] - offsets[0, 0] == pytest.approx(cfg.rig.plate_size_mm * 1e-3)
    rho = cfg.materials.tea.density
    r_max = cfg.particles.spheres.radius_bounds()[1]
    heaviest = rho * 4 / 3 * math.pi * r_max**3
    assert abs(res.generated_mass_kg - 2 * cfg.particles.total_mass) <= heaviest + 1e-12
    half = cfg.rig.plate_size_mm * 0.5e-3
    for k, m in enumerate(res.pile_measurements):
        # each pile stands on its own plate square, round its own cylinder's axis
        assert abs(m.centre[0] - offsets[k, 0]) < half and abs(m.centre[1]) < half
        assert np.hypot(*(m.centre - offsets[k, :2])) < 2 * cfg.rig.cylinder_inner_radius
        assert m.n_particles > 0.8 * res.n_particles / 2
    assert sum(m.n_particles for m in res.pile_measurements) == res.n_particles
    # two independent draws: the piles differ
    a, b = (m.all_round_mean_deg for m in res.pile_measurements)
    assert a != b


def test_two_pile_readings_are_the_means(two_piles):
    _, res, out = two_piles
    d = res.to_dict()
    assert d["n_piles"] == 2 and len(d["piles"]) == 2
    for key in ("angle_all_round_deg", "angle_cone_deg", "angle_level_deg"):
        values = [p[key] for p in d["piles"] if p[key] is not None]
        assert d[key] == pytest.approx(np.mean(values))
        assert d["pile_sd_deg"][key] == pytest.approx(np.std(values, ddof=1))
    paper = np.array([m.angle_deg for m in res.pile_measurements])
    if np.isfinite(paper).any():
        assert res.angle_deg == pytest.approx(np.mean(paper[np.isfinite(paper)]))
    else:  # both piles had a rejected +X or +Y flank: the paper's reading is missing, not made up
        assert np.isnan(res.angle_deg)
    assert (out / "side_view.png").is_file() and (out / "pile1" / "side_view.png").is_file()


def test_pile_seeds_first_is_the_run_seed_others_independent():
    assert pile_seed(7, 0) == 7
    seeds = {pile_seed(7, k) for k in range(1, 6)} | {pile_seed(8, k) for k in range(1, 6)}
    assert len(seeds) == 10 and 7 not in seeds and 8 not in seeds


def test_rest_criterion_waits_for_the_pile_furthest_from_rest():
    """Kinetic energy per mass is judged pile by pile: three piles at rest must not hide a fourth
    still slumping (the average over the run would be a quarter of its value)."""
    from types import SimpleNamespace

    from demcal.rigs.repose import _Run

    cfg = load_repose_config("repose-tiny", {"rig.n_piles": 4})
    run = _Run(cfg, seed=0, out_dir=None, progress=None)
    run.offsets = pile_offsets(cfg)
    n = 10
    pos = np.concatenate([np.tile(o, (n, 1)) + [0.0, 0.0, 0.01] for o in run.offsets])
    vel = np.zeros_like(pos)
    vel[3 * n:] = [0.0, 0.05, 0.0]    # the last pile moves at 5 cm/s, the others are at rest
    m = np.full(len(pos), 2e-6)
    run.sim = SimpleNamespace(positions=lambda: pos, velocities=lambda: vel, angular_velocities=lambda: np.zeros_like(pos),
                              radii=lambda: np.full(len(pos), 1e-3), masses=lambda: m,
                              kinetic_energy=lambda: float(0.5 * (m * (vel**2).sum(axis=1)).sum()))
    # kinetic energy per mass of the moving pile: v^2 / 2
    assert run.criterion_value() == pytest.approx(0.5 * 0.05**2)
    assert run.criterion_value() > 3.9 * run.sim.kinetic_energy() / m.sum()


def test_each_pile_has_its_own_settle_lift_and_rest(two_piles):
    """Several piles: each cylinder lifts when its own pile has settled and stops when it clears
    its own pile; the run's phase times are the longest of each phase."""
    cfg, res, _ = two_piles
    times = res.pile_phase_times
    assert len(times) == 2
    for t in times:
        assert t["settle"] >= cfg.phases.settle_min_time_s and t["rest"] >= cfg.phases.rest_min_time_s
        assert t["lift"] >= cfg.rig.lift_clearance_mm * 1e-3 / cfg.rig.lift_speed
    for phase in ("settle", "lift", "rest"):
        assert res.phase_times[phase] == pytest.approx(max(t[phase] for t in times))
    assert res.to_dict()["pile_phase_times_s"][1]["lift"] == pytest.approx(times[1]["lift"], abs=1e-6)


def test_starting_one_cylinder_leaves_the_others_where_they_are():
    """A cylinder half-way up stays there, still rising, while another starts (the engine once put
    every other moving wall back at the start of its motion for a step: the cylinder dropped
    back onto its pile, overlaps of 54-87 % of a radius)."""
    from demcal.rigs.repose import _Run

    cfg = load_repose_config("repose-tiny", {"rig.n_piles": 3})
    run = _Run(cfg, seed=0, out_dir=None, progress=None)
    run.build()
    run.set_cylinder_speed(0.2, pile=0)
    run.sim.run(0.01)
    run.set_cylinder_speed(0.2, pile=2)   # cylinder 0 is 2 mm up and still moving
    device = run.sim.wall_offset.numpy()
    for k, name in enumerate(run.cylinder_names):
        w = run.sim.model.wall_index(name)
        assert np.allclose(device[w], run.sim.wall_offset_of(name), atol=1e-7), k
    assert run.sim.wall_offset_of(run.cylinder_names[0])[2] == pytest.approx(0.002, rel=0.01)
    run.sim.run(0.01)
    z = [run.sim.wall_offset_of(name)[2] for name in run.cylinder_names]
    assert z == pytest.approx([0.004, 0.0, 0.002], rel=0.02, abs=1e-9)
