"""The whole virtual repose test on the engine (tiny preset: a few hundred spheres).

Checks from outside the code: mass conservation (what the factory made is what lies on the
plate), the cylinder really cleared the pile, the pile spread wider than the cylinder, exact
repeatability for a seed, and the physics: more tea-tea friction gives a steeper pile.
"""

import json
import math
import subprocess
import sys

import numpy as np
import pytest

from demcal.errors import DemcalError
from demcal.rigs.repose import load_repose_config, run_repose_test

pytest.importorskip("demcal.dem.simulation")


VTU_EVERY_S = 0.05


@pytest.fixture(scope="module")
def tiny_result(tmp_path_factory):
    out = tmp_path_factory.mktemp("tiny")
    # vtu_every_s: a ParaView time series of the whole run (issue 13), vtu = false as the preset ships
    cfg = load_repose_config("repose-tiny", {"output.vtu_every_s": VTU_EVERY_S})
    assert cfg.output.vtu is False
    events = []
    res = run_repose_test(cfg, seed=0, out_dir=out, progress=events.append)
    return cfg, res, out, events


def test_tiny_run_makes_a_measured_pile(tiny_result):
    cfg, res, out, events = tiny_result
    rho = cfg.materials.tea.density
    # the factory delivered the configured mass (within half the heaviest sphere)
    r_max = cfg.particles.spheres.radius_bounds()[1]
    assert abs(res.generated_mass_kg - cfg.particles.total_mass) <= 0.5 * rho * 4 / 3 * math.pi * r_max**3 + 1e-12
    # mass conservation: the spheres on the plate weigh the generated mass minus those lost
    on_plate_mass = float(np.sum(rho * 4 / 3 * math.pi * res.final_radii**3))
    assert on_plate_mass <= res.generated_mass_kg * (1 + 1e-6)
    assert res.lost_spheres <= 0.1 * res.n_bodies
    # every sphere still over the plate rests on or above it; the others rolled over the edge
    half = cfg.rig.plate_size_mm * 0.5e-3
    over_plate = np.all(np.abs(res.final_positions[:, :2]) <= half, axis=1)
    assert np.all(res.final_positions[over_plate, 2] > 0.0)
    assert res.lost_spheres >= np.count_nonzero(~over_plate)
    # the pile spread: it is wider than the cylinder and lower than the fill
    r_pile = np.max(np.hypot(*(res.final_positions[:, :2] - res.measurement.centre).T))
    assert r_pile > cfg.rig.cylinder_inner_radius
    assert res.measurement.pile_height_m < cfg.rig.cylinder_height
    # a pile of spheres with rolling friction: a real slope (not flat, not a column)
    assert 5.0 < res.angle_deg < 45.0
    assert math.isfinite(res.measurement.angle_x_deg) and math.isfinite(res.measurement.angle_y_deg)
    # phases ran in order and the lift took at least the clearance distance / speed
    assert list(res.phase_times) == ["fill", "settle", "lift", "rest"]
    assert res.phase_times["lift"] >= cfg.rig.lift_clearance_mm * 1e-3 / cfg.rig.lift_speed
    assert res.simulated_time_s == pytest.approx(sum(res.phase_times.values()), rel=1e-6)
    phases = [e.phase for e in events]
    assert phases.index("settle") < phases.index("lift") < phases.index("rest") < phases.index("measure")


def test_tiny_run_writes_pictures_state_and_json(tiny_result):
    cfg, res, out, _ = tiny_result
    for name in ("result.json", "side_view.png", "height_map.png", "final_state.npz", "config.json"):
        assert (out / name).is_file(), name
    assert any((out / "vtu").glob("*.vtu"))
    data = json.loads((out / "result.json").read_text())
    for key in ("angle_deg", "angle_x_deg", "angle_y_deg", "angle_all_round_deg", "angle_all_round_sd_deg",
                "n_particles", "wall_time_s", "phase_times_s"):
        assert key in data
    assert data["angle_deg"] == pytest.approx(res.angle_deg)
    state = np.load(out / "final_state.npz")
    assert state["positions"].shape == (res.final_positions.shape[0], 3)


def _pvd_entries(path):
    import xml.etree.ElementTree as ET

    root = ET.parse(path).getroot()
    assert root.get("type") == "Collection"
    return [(float(d.get("timestep")), d.get("file")) for d in root.iter("DataSet")]


def test_vtu_every_s_writes_a_series_paraview_and_meshio_read(tiny_result):
    """vtu/particles.pvd and walls.pvd list every frame with its simulated time; meshio reads each frame;
    the frames cover the whole run, VTU_EVERY_S apart, the last is the final state; walls show the lift."""
    import meshio

    cfg, res, out, _ = tiny_result
    vtu = out / "vtu"
    particles, walls = _pvd_entries(vtu / "particles.pvd"), _pvd_entries(vtu / "walls.pvd")
    times = [t for t, _ in particles]
    assert [t for t, _ in walls] == times and len(times) >= res.simulated_time_s / VTU_EVERY_S
    # one frame in each VTU_EVERY_S interval of simulated time (the final state may share the last one)
    intervals = np.floor(np.array(times[:-1]) / VTU_EVERY_S + 1e-9)
    assert np.all(np.diff(intervals) == 1) and np.all(np.diff(times) > 0)
    assert times[-1] == pytest.approx(res.simulated_time_s, abs=1e-9)
    assert sorted(p.name for p in vtu.glob("*.vtu")) == sorted([f for _, f in particles] + [f for _, f in walls])
    counts, tops = [], []
    for (t, pfile), (_, wfile) in zip(particles, walls):
        mesh = meshio.read(vtu / pfile)
        n = len(mesh.points)
        assert set(mesh.point_data) >= {"radius", "velocity", "body_id", "material"}
        assert all(len(v) == n for v in mesh.point_data.values()) and np.all(mesh.point_data["radius"] > 0)
        counts.append(n)
        wall = meshio.read(vtu / wfile)
        assert wall.cells_dict["triangle"].shape[0] == len(wall.cell_data["wall"][0]) > 0
        tops.append(float(wall.points[:, 2].max()))
    # the factory pours during the fill: the count grows to the final pile's spheres
    assert counts[0] < counts[-1] == len(res.final_radii)
    final = meshio.read(vtu / particles[-1][1])
    np.testing.assert_allclose(final.points, res.final_positions, atol=1e-9)
    # the cylinder's top rises by the lift (the plate is the other wall and stays)
    lift = res.phase_times["lift"] * cfg.rig.lift_speed
    assert tops[-1] - tops[0] == pytest.approx(lift, rel=0.05)
    assert res.files["vtu_series"].endswith("particles.pvd")


# Levels of (tea-tea static friction, tea-tea rolling friction): low / middle / high.
FRICTION_LEVELS = [(0.5, 0.1), (0.75, 0.25), (1.0, 0.45)]


@pytest.mark.slow
def test_raising_tea_tea_friction_raises_the_angle():
    angles = []
    for mu_s, mu_r in FRICTION_LEVELS:
        cfg = load_repose_config(
            "repose-tiny", {"tea_tea_static_friction": mu_s, "tea_tea_rolling_friction": mu_r}
        )
        res = run_repose_test(cfg, seed=3)
        angles.append(res.angle_deg)
        print(f"friction level mu_s={mu_s} mu_r={mu_r}: angle {res.angle_deg:.2f} deg "
              f"(+X {res.measurement.angle_x_deg:.2f}, +Y {res.measurement.angle_y_deg:.2f}, "
              f"all round {res.measurement.all_round_mean_deg:.2f})")
    assert all(math.isfinite(a) for a in angles), angles
    assert angles[0] < angles[1] < angles[2], angles
    # the steps are far larger than the seed noise of the tiny preset (docs/repose.md)
    assert angles[1] - angles[0] > 3.0 and angles[2] - angles[1] > 3.0, angles


def test_phase_time_limit_fails_clearly_and_keeps_the_state(tmp_path):
    cfg = load_repose_config(
        "repose-tiny",
        {"particles.total_mass_g": 0.2, "phases.settle_time_limit_s": 0.02, "phases.settle_min_time_s": 0.0,
         "phases.kinetic_energy_per_mass": 1e-12},
    )
    with pytest.raises(DemcalError) as err:
        run_repose_test(cfg, seed=0, out_dir=tmp_path)
    assert err.value.field == "phases.settle_time_limit_s"
    assert "partial state saved" in str(err.value)
    assert (tmp_path / "partial-settle.npz").is_file()


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "demcal.cli", "repose", *args], capture_output=True, text=True)


def test_cli_bad_config_is_one_line_exit_2(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[particles]\nkind = 'spheres'\n[particles.spheres]\nradius_mm = -1.0\n")
    proc = _cli(str(bad))
    assert proc.returncode == 2
    assert "Traceback" not in proc.stderr
    lines = [l for l in proc.stderr.splitlines() if l.strip()]
    assert len(lines) == 1 and "particles.spheres.radius_mm" in lines[0]
    proc = _cli("repose-tiny", "--set", "tea_tea_frictio=0.9")
    assert proc.returncode == 2 and "tea_tea_static_friction" in proc.stderr and "Traceback" not in proc.stderr


@pytest.mark.slow
def test_cli_json_same_seed_gives_the_same_pile(tiny_result, tmp_path):
    """`demcal repose repose-tiny --json --seed 0` repeats the library run exactly."""
    _, res, _, _ = tiny_result
    proc = _cli("repose-tiny", "--json", "--quiet", "--seed", "0", "--out", str(tmp_path))
    assert proc.returncode == 0, proc.stderr
    data = json.loads(proc.stdout)
    assert data["seed"] == 0
    assert data["angle_deg"] == res.angle_deg
    assert data["n_particles"] == res.n_particles
    state = np.load(tmp_path / "final_state.npz")
    assert np.array_equal(state["positions"], res.final_positions)


def test_the_cli_prints_every_response_a_study_can_fit_under_its_key(tiny_result):
    """`demcal repose` names each reading by the key of runner_options.response, with its value."""
    from demcal.rigs.cli import response_lines
    from demcal.rigs.registry import get_rig

    _, res, _, _ = tiny_result
    d = res.to_dict()
    lines = response_lines(d)
    rig = get_rig("repose")
    record_key = {name: alias for alias, name in rig.response_aliases.items()}  # angle_xy_deg is angle_deg here
    responses = {record_key.get(name, name) for name in rig.responses}
    for key in responses - {"angle_x_deg", "angle_y_deg"}:   # +X and +Y print beside angle_deg
        line = next(l for l in lines if l.split()[0] == key)
        assert (f"{d[key]:.2f}°" in line) if d[key] is not None else ("n/a" in line)
    assert f"+X {d['angle_x_deg']:.2f}°" in next(l for l in lines if l.split()[0] == "angle_deg")
    # several piles: the header says so and each reading carries the sd between the piles
    multi = dict(d, n_piles=4, pile_sd_deg={"angle_cone_deg": 1.234})
    lines = response_lines(multi)
    assert "means over 4 piles" in lines[0]
    assert "+- 1.23°" in next(l for l in lines if l.split()[0] == "angle_cone_deg")
