"""ReposeConfig: the paper's values as defaults, overrides, and one clear error per bad field."""

import math
from pathlib import Path

import pytest

from demcal.dem.materials import Material, rayleigh_time_step
from demcal.errors import DemcalError
from demcal.rigs.repose_config import (
    INTERACTION_PARAMETERS,
    ReposeConfig,
    load_repose_config,
    parse_override_pairs,
)

REPO = Path(__file__).resolve().parents[2]


def test_defaults_are_the_seed_paper_values():
    cfg = ReposeConfig()
    # section 2.4 / 2.6
    assert cfg.rig.cylinder_inner_diameter_mm == 100.0
    assert cfg.rig.cylinder_height_mm == 200.0
    assert cfg.rig.lift_speed == 0.2
    assert cfg.particles.total_mass_g == 55.0
    rates = {t.name: t.mass_rate for t in cfg.particles.templates}
    assert rates == {"single_bud": 0.002, "one_bud_one_leaf": 0.018, "one_bud_two_leaves": 0.035}
    # section 2.5.2
    assert cfg.particles.sphere_radius_mm == 0.25
    assert cfg.particles.contact_radius_mm == 0.3
    # Table 2 intrinsic values
    tea, pvc = cfg.materials.tea, cfg.materials.pvc
    assert (tea.density, tea.shear_modulus, tea.poisson_ratio) == (851.4, 3.3e6, 0.4)
    assert (pvc.density, pvc.shear_modulus, pvc.poisson_ratio) == (1200.0, 1.8e10, 0.45)
    # Table 2 ranges: defaults are their middles
    ranges = {
        "tea_tea_restitution": (0.01, 0.09),
        "tea_tea_static_friction": (0.8, 1.0),
        "tea_tea_rolling_friction": (0.01, 0.2),
        "tea_pvc_restitution": (0.01, 0.2),
        "tea_pvc_static_friction": (0.6, 0.8),
        "tea_pvc_rolling_friction": (0.01, 0.05),
    }
    for name, (lo, hi) in ranges.items():
        assert getattr(cfg.interactions, name) == pytest.approx((lo + hi) / 2), name
    # Table 3 (MPa -> Pa)
    b = cfg.bonds
    assert (b.normal_stiffness_per_area, b.shear_stiffness_per_area) == (5e9, 3e9)
    assert (b.critical_normal_stress, b.critical_shear_stress) == (1.6e9, 1.2e9)


def test_six_parameter_names_and_dotted_paths_override():
    cfg = load_repose_config(
        None, {"tea_tea_static_friction": 0.95, "tea_pvc_rolling_friction": 0.02, "rig.lift_speed": 0.1}
    )
    assert cfg.interactions.tea_tea_static_friction == 0.95
    assert cfg.interactions.tea_pvc_rolling_friction == 0.02
    assert cfg.rig.lift_speed == 0.1
    assert set(INTERACTION_PARAMETERS) == {
        "tea_tea_restitution", "tea_tea_static_friction", "tea_tea_rolling_friction",
        "tea_pvc_restitution", "tea_pvc_static_friction", "tea_pvc_rolling_friction",
    }
    cfg2 = load_repose_config(None, {"particles.templates.1.mass_rate": 0.01})
    assert cfg2.particles.templates[1].mass_rate == 0.01


def test_unknown_override_names_the_closest_and_its_sections_names():
    with pytest.raises(DemcalError) as err:
        load_repose_config(None, {"tea_tea_friction": 0.9})
    msg = str(err.value)
    assert err.value.field == "tea_tea_friction"
    assert "did you mean tea_tea_static_friction" in msg
    assert "rig.*" in msg and "solver.*" in msg and "rig.lift_speed" not in msg  # sections, not 90 paths
    # a typo inside a section: the names of that section only, the closest first
    with pytest.raises(DemcalError) as err:
        load_repose_config(None, {"rig.cylinder_diameter": 0.1})
    msg = str(err.value)
    assert "did you mean rig.cylinder_inner_diameter_mm" in msg and "names under rig.:" in msg
    assert "rig.lift_speed" in msg and "solver.dt" not in msg
    with pytest.raises(DemcalError, match="did you mean solver.dt"):
        load_repose_config(None, {"solver.dtt": 1e-6})


def test_a_misspelt_toml_key_names_the_setting_it_may_have_meant(tmp_path):
    cases = {
        "[rig]\nlift_sped = 0.1\n": ("rig.lift_sped", "did you mean lift_speed?"),
        "[solvr]\ndt = 1e-6\n": ("solvr", "did you mean solver?"),
        "lift_speed = 0.1\n": ("lift_speed", "did you mean rig.lift_speed?"),  # a key of another table
    }
    for text, (field, hint) in cases.items():
        path = tmp_path / "rig.toml"
        path.write_text(text)
        with pytest.raises(DemcalError) as err:
            load_repose_config(path)
        assert err.value.field == field and hint in str(err.value), str(err.value)
    path.write_text("[rig]\nzzz = 1\n")  # nothing like it: no guess
    with pytest.raises(DemcalError) as err:
        load_repose_config(path)
    assert "did you mean" not in str(err.value) and "is not a known setting" in str(err.value)


def test_cli_style_pairs_parse_toml_values():
    out = parse_override_pairs(["rig.lift_speed=0.1", "particles.kind=spheres", 'name="x y"', "output.vtu=false"])
    assert out == {"rig.lift_speed": 0.1, "particles.kind": "spheres", "name": "x y", "output.vtu": False}
    with pytest.raises(DemcalError, match="KEY=VALUE"):
        parse_override_pairs(["rig.lift_speed"])


@pytest.mark.parametrize(
    "overrides, field",
    [
        ({"particles.sphere_radius_mm": -0.25}, "particles.sphere_radius_mm"),
        ({"particles.kind": "spheres", "particles.spheres.radius_mm": -1.0}, "particles.spheres.radius_mm"),
        ({"rig.cylinder_inner_diameter_mm": 0.0}, "rig.cylinder_inner_diameter_mm"),
        ({"rig.cylinder_inner_diameter_mm": 0.8}, "rig.cylinder_inner_diameter_mm"),
        ({"tea_tea_restitution": 0.0}, "interactions.tea_tea_restitution"),
        ({"tea_pvc_restitution": 1.2}, "interactions.tea_pvc_restitution"),
        ({"tea_tea_static_friction": -0.1}, "interactions.tea_tea_static_friction"),
        ({"particles.total_mass_g": 1000.0}, "particles.total_mass_g"),
        ({"particles.templates.0.mass_rate": 0.0}, "particles.templates.0.mass_rate"),
        ({"materials.tea.poisson_ratio": 0.5}, "materials.tea.poisson_ratio"),
        ({"rig.plate_size_mm": 90.0}, "rig.plate_size_mm"),
        ({"particles.contact_radius_mm": 0.2}, "particles"),
        ({"factory.schedule": "sometimes"}, "factory.schedule"),
        ({"rig.n_piles": 0}, "rig.n_piles"),
        ({"measure.min_r2": 1.0}, "measure.min_r2"),
        ({"measure.min_span_fraction": -0.1}, "measure.min_span_fraction"),
        ({"measure.n_wedges": 2}, "measure"),
    ],
)
def test_impossible_values_name_the_field(overrides, field):
    with pytest.raises(DemcalError) as err:
        load_repose_config(None, overrides)
    assert err.value.field == field
    assert str(err.value).startswith(field)


def test_missing_value_in_toml_names_the_field(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[particles]\nkind = "templates"\n[[particles.templates]]\nname = "single_bud"\n')
    with pytest.raises(DemcalError) as err:
        load_repose_config(bad)
    assert err.value.field == "particles.templates.0.mass_rate"
    assert "missing" in str(err.value)


def test_unknown_toml_key_and_bad_syntax(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("[rig]\ncylinder_radius_mm = 50\n")
    with pytest.raises(DemcalError) as err:
        load_repose_config(bad)
    assert err.value.field == "rig.cylinder_radius_mm"
    bad.write_text("[rig\n")
    with pytest.raises(DemcalError, match="TOML"):
        load_repose_config(bad)
    with pytest.raises(DemcalError) as err:
        load_repose_config(tmp_path / "nope.toml")
    assert err.value.field == "config"


def test_presets_load_from_package_and_examples_point_at_them():
    for name in ("repose-quick", "repose-tiny", "repose-paper"):
        from_pkg = load_repose_config(name)
        example = REPO / "examples" / f"{name}.toml"
        # one source: an example is a link to the package data, not a copy
        assert example.is_symlink() and example.resolve() == (REPO / "src/demcal/data/rigs" / f"{name}.toml").resolve()
        assert load_repose_config(example) == from_pkg


def test_rayleigh_step_matches_hand_value():
    # pi R sqrt(rho/G) / (0.1631 nu + 0.8766) for R 0.25 mm, tea (Table 2)
    expected = math.pi * 0.25e-3 * math.sqrt(851.4 / 3.3e6) / (0.1631 * 0.4 + 0.8766)
    assert rayleigh_time_step(Material("tea", 851.4, 3.3e6, 0.4), 0.25e-3) == pytest.approx(expected)
    assert expected == pytest.approx(1.34e-5, rel=0.01)


def test_rolling_model_is_a_solver_setting_with_a_named_error():
    cfg = ReposeConfig()
    assert (cfg.solver.rolling_model, cfg.solver.rolling_reversal_cap) == ("A", True)  # EDEM type A
    cfg = load_repose_config(None, {"solver.rolling_model": "cdt", "solver.rolling_reversal_cap": False})
    assert (cfg.solver.rolling_model, cfg.solver.rolling_reversal_cap) == ("cdt", False)
    with pytest.raises(DemcalError) as err:
        load_repose_config(None, {"solver.rolling_model": "B"})
    assert err.value.field == "solver.rolling_model"
    assert str(err.value).startswith("solver.rolling_model") and "'cdt'" in str(err.value)


def test_rolling_settings_reach_the_rig_simulation(monkeypatch):
    """The rig passes solver.rolling_model / rolling_reversal_cap to Simulation (no stepping)."""
    pytest.importorskip("warp")
    import demcal.dem as dem
    from demcal.rigs.repose import _Run

    seen = {}

    class _Stop(Exception):
        pass

    def fake_simulation(model, **kwargs):
        seen.update(kwargs)
        raise _Stop

    monkeypatch.setattr(dem, "Simulation", fake_simulation)
    cfg = load_repose_config("repose-tiny", {"solver.rolling_model": "cdt", "solver.rolling_reversal_cap": False,
                                             "output.pictures": False, "output.vtu": False})
    with pytest.raises(_Stop):
        _Run(cfg, seed=0, out_dir=None, progress=None).build()
    assert seen["rolling_model"] == "cdt" and seen["rolling_reversal_cap"] is False


def test_measure_section_reaches_the_measurement():
    from demcal.rigs.repose import measure_options

    cfg = load_repose_config("repose-quick", {"measure.min_r2": 0.3, "measure.min_span_fraction": 0.1,
                                              "measure.n_wedges": 0})
    opts = measure_options(cfg)
    assert (opts["min_r2"], opts["min_span_fraction"], opts["n_wedges"]) == (0.3, 0.1, 0)
    assert opts["n_sectors"] == 24
    # the shipped quick preset: four 5 g piles in 80 mm cylinders, each its own plate square
    quick = load_repose_config("repose-quick")
    assert (quick.rig.n_piles, quick.particles.total_mass_g, quick.rig.cylinder_inner_diameter_mm) == (4, 5.0, 80.0)


@pytest.mark.parametrize(
    "overrides, field, needle",
    [
        ({"rig.lift_speed": math.inf}, "rig.lift_speed", "finite"),
        ({"materials.tea.density": math.inf}, "materials.tea.density", "finite"),
        ({"tea_tea_static_friction": math.nan}, "interactions.tea_tea_static_friction", "finite"),
        ({"phases.fill_time_limit_s": math.inf}, "phases.fill_time_limit_s", "finite"),
        ({"rig.lift_speed": 50.0}, "rig.lift_speed", "10 m/s"),
        ({"materials.tea.density": 1e5}, "materials.tea.density", "osmium"),
        ({"materials.pvc.shear_modulus": 1e13}, "materials.pvc.shear_modulus", "diamond"),
        ({"phases.rest_time_limit_s": 1e6}, "phases.rest_time_limit_s", "simulated seconds"),
        ({"solver.dt": 1.0}, "solver.dt", "Rayleigh step"),
        ({"rig.cylinder_segments": 10**9}, "rig.cylinder_segments", "<= 4096"),
        ({"tea_tea_static_friction": 11.0}, "interactions.tea_tea_static_friction", "Table 2"),
        ({"tea_pvc_rolling_friction": 2.0}, "interactions.tea_pvc_rolling_friction", "lever arm"),
        ({"materials.tea.name": "zz\nshell touch PWNED\n#"}, "materials.tea.name", "a letter, then"),
        ({"particles.templates.99.mass_rate": 1.0}, "particles.templates.99.mass_rate", "only 3 entries"),
    ],
)
def test_infinite_and_implausible_values_are_refused_with_the_reason(overrides, field, needle):
    """`gt=0` alone let inf through (an inf density ran a whole study); upper bounds say why."""
    with pytest.raises(DemcalError) as err:
        load_repose_config(None, overrides)
    assert err.value.field == field
    assert needle in str(err.value)
    assert "\n" not in str(err.value)


def test_empty_keyless_binary_and_directory_tomls_are_errors(tmp_path):
    """An empty file used to load the paper's full scale (~10^6 spheres) silently."""
    for name, text in (("empty.toml", ""), ("comments.toml", "# my rig\n"), ("tables.toml", "[rig]\n[solver]\n")):
        (tmp_path / name).write_text(text)
        with pytest.raises(DemcalError, match="sets no keys.*repose-quick") as err:
            load_repose_config(tmp_path / name)
        assert err.value.field == "config"
    (tmp_path / "binary.toml").write_bytes(bytes(range(256)) * 4)
    with pytest.raises(DemcalError, match="binary file"):
        load_repose_config(tmp_path / "binary.toml")
    (tmp_path / "latin1.toml").write_bytes("name = 'caf\xe9'\n".encode("latin-1"))
    with pytest.raises(DemcalError, match="not UTF-8"):
        load_repose_config(tmp_path / "latin1.toml")
    (tmp_path / "rig.toml").mkdir()
    with pytest.raises(DemcalError, match="is a directory"):
        load_repose_config(tmp_path / "rig.toml")
    # one key is enough: the rest are the defaults
    (tmp_path / "one.toml").write_text("[rig]\nlift_speed = 0.1\n")
    assert load_repose_config(tmp_path / "one.toml").rig.lift_speed == 0.1


def test_a_sphere_count_beyond_one_gpu_is_refused():
    # the paper's 55 g of 0.25 mm spheres: ~1e6 (the estimate is exact for the paper's radius)
    assert load_repose_config("repose-paper").estimated_sphere_count() == pytest.approx(9.87e5, rel=0.01)
    with pytest.raises(DemcalError, match="1.5e\\+10 spheres") as err:
        load_repose_config("repose-paper", {"particles.sphere_radius_mm": 0.01, "particles.contact_radius_mm": 0.012})
    assert err.value.field == "particles.total_mass_g"


def test_an_override_the_particle_kind_ignores_is_a_warning():
    from demcal.errors import DemcalWarning

    # repose-tiny pours plain spheres: a template file set on it would silently change nothing
    with pytest.warns(DemcalWarning, match="particles.templates.0.file: has no effect.*'spheres'"):
        load_repose_config("repose-tiny", {"particles.templates.0.file": "leaf.npz"})
    with pytest.warns(DemcalWarning, match="particles.spheres.radius_mm: has no effect"):
        load_repose_config("repose-quick", {"particles.spheres.radius_mm": 2.0})
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("error", DemcalWarning)
        load_repose_config("repose-tiny", {"particles.spheres.radius_mm": 1.5, "tea_tea_static_friction": 0.5})


def test_template_spheres_much_wider_than_the_leaf_are_refused_naming_the_radius():
    from demcal.rigs.repose import build_species

    # the quick preset's 2 mm spheres (4 mm on the 3.8 mm bud: 5 spheres) still build
    assert len(build_species(load_repose_config("repose-quick"))) == 3
    cfg = load_repose_config("repose-quick", {"particles.sphere_radius_mm": 5, "particles.contact_radius_mm": 6})
    with pytest.raises(DemcalError) as err:
        build_species(cfg)
    assert err.value.field == "particles.sphere_radius_mm", str(err.value)
    assert "more than twice the single_bud's width 3.8 mm" in str(err.value)
    assert "sphere_radius:" not in str(err.value)  # the builder's own argument name is not repeated


def test_a_whole_tables_check_does_not_echo_the_table():
    with pytest.raises(DemcalError) as err:
        load_repose_config("repose-quick", {"particles.sphere_radius_mm": 5})
    msg = str(err.value)
    assert "contact_radius_mm=2.4 is smaller than sphere_radius_mm=5.0" in msg and "{" not in msg, msg


def test_the_section_guess_needs_a_model_with_defaults_and_names_the_closest_setting():
    """`_path_meant` guesses SECTION.KEY from a model's defaults; a model that cannot be built
    without input (a required field) gives no guess instead of an error."""
    from pydantic import BaseModel

    from demcal.rigs.config_io import _path_meant

    class Required(BaseModel):
        x: float

    class Section(BaseModel):
        gravity: float = 9.81

    class Top(BaseModel):
        sec: Section = Section()

    assert _path_meant("gravty", Required) == ""
    assert _path_meant("gravty", Top) == " (did you mean sec.gravity?)"
    assert _path_meant("zzzz", Top) == ""
