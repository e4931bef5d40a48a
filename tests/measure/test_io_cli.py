"""Pile file readers, pictures and the `demcal measure repose` / `demcal lab repose-photo` commands."""

import json
import subprocess
import sys

import numpy as np
import pytest
from skimage.io import imsave
from typer.testing import CliRunner

from demcal.errors import DemcalError
from demcal.measure import measure_repose_angle, read_pile
from demcal.measure.plots import plot_height_map, plot_photo_measurement, plot_side_view
from measure_synthetic import synthetic_photo, synthetic_pile

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def pile():
    return synthetic_pile(32.62, seed=0)


def write_csv(path, positions, radii, header="x,y,z,radius"):
    np.savetxt(path, np.column_stack([positions, radii]), delimiter=",", header=header, comments="")


def test_csv_roundtrip_any_column_order(tmp_path, pile):
    positions, radii = pile
    path = tmp_path / "pile.csv"
    data = np.column_stack([radii, np.arange(len(radii)), positions[:, 2], positions[:, 0], positions[:, 1]])
    np.savetxt(path, data, delimiter=",", header=" Radius,id,Z,X ,y", comments="")
    p, r = read_pile(path)
    assert np.allclose(p, positions) and np.allclose(r, radii)


def test_csv_missing_column_is_named(tmp_path, pile):
    path = tmp_path / "pile.csv"
    np.savetxt(path, np.column_stack([pile[0], pile[1]]), delimiter=",", header="x,y,z,r", comments="")
    with pytest.raises(DemcalError, match="radius") as info:
        read_pile(path)
    assert "column radius" in str(info.value)


def test_csv_non_numeric_names_line(tmp_path):
    path = tmp_path / "pile.csv"
    path.write_text("x,y,z,radius\n0,0,0,0.001\n0,0,abc,0.001\n")
    with pytest.raises(DemcalError, match="line 3"):
        read_pile(path)


def test_npz_both_layouts(tmp_path, pile):
    positions, radii = pile
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    np.savez(a, positions=positions, radii=radii)
    np.savez(b, x=positions[:, 0], y=positions[:, 1], z=positions[:, 2], radius=radii)
    for path in (a, b):
        p, r = read_pile(path)
        assert np.allclose(p, positions) and np.allclose(r, radii)


def test_npz_wrong_keys_and_other_files(tmp_path):
    path = tmp_path / "c.npz"
    np.savez(path, pos=np.zeros((3, 3)))
    with pytest.raises(DemcalError, match="positions"):
        read_pile(path)
    with pytest.raises(DemcalError, match="no such file"):
        read_pile(tmp_path / "missing.csv")
    other = tmp_path / "pile.vtu"
    other.write_text("x")
    with pytest.raises(DemcalError, match="unknown pile file type"):
        read_pile(other)


def test_pictures_are_pngs(tmp_path, pile):
    positions, radii = pile
    m = measure_repose_angle(positions, radii, n_sectors=12)
    side = plot_side_view(m, tmp_path / "side.png", positions, radii)
    top = plot_height_map(m, tmp_path / "top.png")
    img = synthetic_photo(32.62, seed=0)
    from demcal.measure import measure_repose_photo

    photo = plot_photo_measurement(measure_repose_photo(img), img, tmp_path / "photo.png")
    for path in (side, top, photo):
        assert path.read_bytes()[:8] == PNG_MAGIC and path.stat().st_size > 20_000
    with pytest.raises(DemcalError, match="png"):
        plot_height_map(m, tmp_path / "top.jpg")


def test_cli_measure_repose_json(tmp_path, pile):
    from demcal.cli import app

    path = tmp_path / "pile.csv"
    write_csv(path, *pile)
    out, top = tmp_path / "side.png", tmp_path / "top.png"
    result = CliRunner().invoke(app, ["measure", "repose", str(path), "--json", "--sectors", "12",
                                      "--plot", str(out), "--height-map", str(top)])
    assert result.exit_code == 0, result.output
    d = json.loads(result.output)
    for key in ("angle_deg", "angle_x_deg", "angle_y_deg", "angle_all_round_deg", "angle_all_round_sd_deg",
                "n_particles"):
        assert key in d
    assert abs(d["angle_deg"] - 32.62) < 0.5
    assert len(d["sectors"]) == 12
    assert out.read_bytes()[:8] == PNG_MAGIC and top.read_bytes()[:8] == PNG_MAGIC


def test_cli_text_output_and_photo(tmp_path, pile):
    from demcal.cli import app

    path = tmp_path / "pile.npz"
    np.savez(path, positions=pile[0], radii=pile[1])
    result = CliRunner().invoke(app, ["measure", "repose", str(path)])
    assert result.exit_code == 0, result.output
    assert result.output.startswith("repose angle ")
    photo = tmp_path / "photo.png"
    imsave(photo, synthetic_photo(32.62, seed=4))
    result = CliRunner().invoke(app, ["lab", "repose-photo", str(photo), "--json"])
    assert result.exit_code == 0, result.output
    d = json.loads(result.output)
    assert abs(d["angle_deg"] - 32.62) < 0.5
    assert {"angle_left_deg", "angle_right_deg"} <= set(d)


@pytest.mark.parametrize("args, message", [
    (["measure", "repose", "{tmp}/missing.csv"], "no such file"),
    (["measure", "repose", "{tmp}/bad.csv"], "column"),
    (["lab", "repose-photo", "{tmp}/bad.csv"], "cannot read"),
])
def test_cli_bad_input_is_one_error_exit_2(tmp_path, args, message):
    (tmp_path / "bad.csv").write_text("x,y,radius\n0,0,1\n")
    args = [a.format(tmp=tmp_path) for a in args]
    proc = subprocess.run([sys.executable, "-c", "from demcal.cli import main; main()", *args],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and message in lines[0]


def test_engine_checkpoint_gives_its_active_spheres(tmp_path):
    dem = pytest.importorskip("demcal.dem")
    try:
        b = dem.ModelBuilder(gravity=(0.0, 0.0, -9.81))
        b.add_material(dem.Material("tea", 1000.0, 1e6, 0.3))
        b.set_interaction("tea", "tea", dem.Interaction(0.5, 0.5, 0.05))
        positions = np.array([[0.0, 0.0, 0.001], [0.003, 0.0, 0.001], [0.0, 0.003, 0.001]])
        b.add_spheres(positions, np.array([1e-3, 1.2e-3, 0.8e-3]), material="tea")
        b.reserve(10)   # 7 unused slots must not be read as spheres
        b.set_domain((-0.05, -0.05, -0.01), (0.05, 0.05, 0.05))
        sim = dem.Simulation(b.finalize(device="cpu"), seed=0)
    except (ImportError, AttributeError, NotImplementedError) as exc:  # engine not landed
        pytest.skip(f"engine unavailable: {exc}")
    path = tmp_path / "checkpoint.npz"
    sim.save_checkpoint(path)
    p, r = read_pile(path)
    assert np.allclose(p, sim.positions()) and np.allclose(r, sim.radii())
    assert np.allclose(np.sort(r), [0.8e-3, 1e-3, 1.2e-3])


def test_absurd_radius_duplicated_column_and_binary_files_are_errors(tmp_path, pile):
    positions, radii = pile
    big = radii.copy()
    big[5] = 1e300   # one absurd radius: the measurement would link every pair instead of failing
    path = tmp_path / "big.csv"
    write_csv(path, positions, big)
    with pytest.raises(DemcalError, match="particle 6 has radius 1e\\+300") as info:
        read_pile(path)
    assert info.value.field == "column radius"
    path.write_text("x,y,z,radius,x\n0,0,0,0.001,5\n")
    with pytest.raises(DemcalError, match="names x more than once"):
        read_pile(path)
    junk = bytes((i * 7919 + 13) % 256 for i in range(3000))
    for name in ("junk.csv", "junk.npz"):
        (tmp_path / name).write_bytes(junk)
        with pytest.raises(DemcalError) as info:
            read_pile(tmp_path / name)
        assert "allow_pickle" not in str(info.value) and ("binary" in str(info.value) or "not an .npz" in str(info.value))
    with pytest.raises(DemcalError, match="is a directory"):
        read_pile(tmp_path)


def test_unwritable_plot_fails_before_the_measurement(tmp_path, pile, monkeypatch, capsys):
    import demcal.measure.repose as repose
    from demcal.cli import main

    path = tmp_path / "pile.csv"
    write_csv(path, *pile)
    blocker = tmp_path / "file"
    blocker.write_text("")

    def no_measurement(*args, **kwargs):
        raise AssertionError("measured before the output was checked")

    monkeypatch.setattr(repose, "measure_repose_angle", no_measurement)
    with pytest.raises(SystemExit) as info:
        main(["measure", "repose", str(path), "--plot", str(blocker / "side.png")])
    err = capsys.readouterr().err
    assert info.value.code == 2 and "--plot" in err and err.count("\n") == 1


def test_a_pile_below_the_plate_says_how_many_particles_fell_below(pile):
    # a pile exported with its plate at z = -50 mm, measured against the default plate_z = 0: the error
    # said only "the largest linked group has 0 particles", not that every particle was under the plate
    positions, radii = pile
    with pytest.raises(DemcalError, match=rf"{len(radii)} of {len(radii)} particles lie below plate_z = 0 m"):
        measure_repose_angle(positions - [0.0, 0.0, 0.05], radii)
    m = measure_repose_angle(positions - [0.0, 0.0, 0.05], radii, plate_z=-0.05)
    assert m.angle_deg == pytest.approx(measure_repose_angle(positions, radii).angle_deg, abs=1e-9)


def test_a_pile_saved_in_millimetres_is_measured_with_a_unit_warning(pile):
    # the angle does not depend on the unit, but the reported height and centre would be 1000x off, silently
    from demcal.errors import DemcalWarning

    positions, radii = pile
    metres = measure_repose_angle(positions, radii)
    with pytest.warns(DemcalWarning, match=r"radii: the median particle radius is .* m: .* divide them by 1000"):
        millimetres = measure_repose_angle(positions * 1e3, radii * 1e3)
    assert millimetres.angle_deg == pytest.approx(metres.angle_deg, abs=1e-6)
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", DemcalWarning)  # a pile in metres: no warning
        measure_repose_angle(positions, radii)
