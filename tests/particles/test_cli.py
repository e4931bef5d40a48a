"""`demcal particles` commands."""

import json

from typer.testing import CliRunner

from demcal.cli import app
from demcal.particles import builtin_mesh_path

runner = CliRunner()


def test_builtin_fill_info_round_trip(tmp_path):
    r = runner.invoke(app, ["particles", "builtin", "single_bud", "--radius-mm", "0.5", "--out", str(tmp_path / "b.npz"),
                            "--csv", str(tmp_path / "b.csv"), "--png", str(tmp_path / "b.png")])
    assert r.exit_code == 0, r.output
    d = json.loads(r.output)
    assert d["n_spheres"] == 60 and d["n_bodies"] == 1
    r2 = runner.invoke(app, ["particles", "info", str(tmp_path / "b.csv")])
    assert r2.exit_code == 0 and json.loads(r2.output)["n_bonds"] == d["n_bonds"]
    assert (tmp_path / "b.png").stat().st_size > 1000
    r3 = runner.invoke(app, ["particles", "fill", str(builtin_mesh_path("single_bud")), "--radius-mm", "0.5",
                             "--out", str(tmp_path / "f.npz")])
    assert r3.exit_code == 0 and json.loads(r3.output)["n_spheres"] > 40


def test_bad_mesh_is_a_demcal_error(tmp_path):
    bad = tmp_path / "open.stl"
    bad.write_text("solid x\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\n"
                   "endloop\nendfacet\nendsolid x\n")
    r = runner.invoke(app, ["particles", "fill", str(bad)])
    assert r.exit_code != 0
    assert "open" in str(r.exception)


def demcal(capsys, *args):
    """`demcal ARGS` in-process through the console entry point: (exit code, stdout, stderr)."""
    import pytest

    from demcal.cli import main

    with pytest.raises(SystemExit) as info:
        main([str(a) for a in args])
    out = capsys.readouterr()
    return info.value.code, out.out, out.err


def test_random_bytes_are_not_a_mesh_or_a_template(tmp_path, capsys):
    junk = bytes((i * 7919 + 13) % 256 for i in range(3000))
    (tmp_path / "scan.stl").write_bytes(junk)
    (tmp_path / "t.npz").write_bytes(junk)
    code, _, err = demcal(capsys, "particles", "fill", tmp_path / "scan.stl")
    assert code == 2 and "is not an STL" in err and "charset" not in err and err.count("\n") == 1
    code, _, err = demcal(capsys, "particles", "info", tmp_path / "t.npz")
    assert code == 2 and "not an .npz archive" in err and "allow_pickle" not in err


def test_contact_factor_at_most_one_is_refused(capsys):
    code, out, err = demcal(capsys, "particles", "fill", builtin_mesh_path("single_bud"), "--radius-mm", "0.5",
                            "--contact-factor", "0.5")
    assert code == 2 and out == "" and "contact_radius_factor" in err and "bonds no two spheres" in err


def test_unwritable_png_writes_nothing(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("a file, not a folder")
    code, out, err = demcal(capsys, "particles", "builtin", "single_bud", "--out", tmp_path / "t.npz",
                            "--png", blocker / "p.png")
    assert code == 2 and "--png" in err and out == ""
    assert sorted(p.name for p in tmp_path.iterdir()) == ["file"]  # no t.npz left behind


def test_two_shells_warn_that_the_template_falls_apart(tmp_path, capsys):
    import trimesh

    a, b = trimesh.creation.box((3, 3, 1)), trimesh.creation.box((3, 3, 1))
    b.apply_translation([5, 0, 0])
    trimesh.util.concatenate([a, b]).export(tmp_path / "two.stl")
    code, out, err = demcal(capsys, "particles", "fill", tmp_path / "two.stl", "--no-align")
    assert code == 0 and json.loads(out)["n_bodies"] == 2
    assert err.startswith("warning:") and "falls apart into 2" in err and err.count("\n") == 1


def test_cli_fill_and_fill_mesh_align_alike_and_give_the_documented_count(capsys):
    """One default for the scan path: `demcal particles fill` and fill_mesh both align, so the shipped
    two-leaf STL fills to the 3333 spheres docs/particles.md quotes either way."""
    import inspect

    from demcal.particles import fill_mesh
    from demcal.particles.cli import fill

    assert inspect.signature(fill_mesh).parameters["align"].default is True
    assert inspect.signature(fill).parameters["align"].default.default is True
    stl = builtin_mesh_path("one_bud_two_leaves")
    code, out, _ = demcal(capsys, "particles", "fill", stl)
    assert code == 0
    from_cli = json.loads(out)
    api = fill_mesh(stl, 0.25e-3)
    assert from_cli["n_spheres"] == api.n_spheres == 3333 and from_cli["n_bonds"] == api.n_bonds
    code, out, _ = demcal(capsys, "particles", "fill", stl, "--no-align")
    assert json.loads(out)["n_spheres"] == fill_mesh(stl, 0.25e-3, align=False).n_spheres == 3346


def test_fill_reports_the_scans_own_mass_and_warns_for_a_sheet_thinner_than_the_spheres(tmp_path, capsys):
    import trimesh

    for t in (0.1, 0.3, 10.0):  # mm: a sheet a fifth of a sphere diameter, one as thick as a layer, a block
        trimesh.creation.box((20.0, 10.0, t)).export(tmp_path / f"slab{t}.stl")
    code, out, err = demcal(capsys, "particles", "fill", tmp_path / "slab0.1.stl")
    d = json.loads(out)
    assert code == 0 and abs(d["mesh_volume_mm3"] - 20.0) < 1e-6 and abs(d["mesh_mass_mg"] - 20.0 * 0.8514) < 1e-6
    # one hexagonal layer holds 2 pi r / (3 sqrt 3) of sphere volume per unit area: 1.209 r / t times the sheet
    assert abs(d["mass_ratio_spheres_to_mesh"] / (1.2092 * 0.25 / 0.1) - 1) < 0.05
    assert err.startswith("warning: slab0.1") and "--density" in err and err.count("\n") == 1
    proposed = float(err.split("--density ")[1].split(",")[0])
    assert abs(proposed - 851.4 / d["mass_ratio_spheres_to_mesh"]) < 0.5
    code, out, err = demcal(capsys, "particles", "fill", tmp_path / "slab0.3.stl")
    assert abs(json.loads(out)["mass_ratio_spheres_to_mesh"] / (1.2092 * 0.25 / 0.3) - 1) < 0.05 and "weigh" not in err
    code, out, err = demcal(capsys, "particles", "fill", tmp_path / "slab10.0.stl")
    # a thick block: close packing, pi / (3 sqrt 2) = 0.7405 of the volume, less the rim the lattice misses
    assert 0.65 < json.loads(out)["mass_ratio_spheres_to_mesh"] <= 0.7405 + 0.02 and "weigh" not in err
