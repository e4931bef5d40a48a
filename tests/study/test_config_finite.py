"""The study config is finite, its material names are the exports' names, and a bad TOML file is named:
each is one DemcalError naming the field, raised before any run."""

from __future__ import annotations

import math

import pytest

from demcal.errors import DemcalError
from demcal.study.config import load_study_config, parse_study_config
from demcal.study.preflight import check_dask_address
from study_helpers import TABLE2, study_dict, write_toml

INF, NAN = math.inf, math.nan


def with_material(name: str = "tea", **values) -> dict:
    materials = study_dict()["materials"]
    materials[name] = {**materials.get(name, materials["tea"]), **values}
    return materials


NON_FINITE = {
    "density inf": (dict(materials=with_material(density_kg_m3=INF)), "materials.tea.density_kg_m3"),
    "density nan": (dict(materials=with_material(density_kg_m3=NAN)), "materials.tea.density_kg_m3"),
    "shear modulus inf": (dict(materials=with_material("pvc", shear_modulus_pa=INF)), "materials.pvc.shear_modulus_pa"),
    "poisson nan": (dict(materials=with_material(poisson_ratio=NAN)), "materials.tea.poisson_ratio"),
    "target nan": (dict(target={"angle_deg": NAN}), "target.angle_deg"),
    "replicate inf": (dict(target={"replicates_deg": [32.0, INF]}), "target.replicates_deg"),
    "template rate inf": (dict(templates=[{"name": "single_bud", "mass_rate_kg_s": INF}]),
                          "templates[single_bud].mass_rate_kg_s"),
    "step size inf": (dict(steepest_ascent={"step_sizes": {"tea_tea_static_friction": INF}}),
                      "steepest_ascent.step_sizes.tea_tea_static_friction"),
    "path nan": (dict(steepest_ascent={"path": {"tea_tea_static_friction": [0.8, NAN, 0.9, 0.95, 1.0]}}),
                 "steepest_ascent.path"),
    "box level inf": (dict(box_behnken={"levels": {"tea_tea_static_friction": [0.8, INF]}}), "box_behnken.levels"),
    "alpha nan": (dict(verification={"alpha": NAN}), "verification.alpha"),
    "optimum target inf": (dict(optimum={"target_deg": INF}), "optimum.target_deg"),
}


@pytest.mark.parametrize("case", NON_FINITE, ids=list(NON_FINITE))
def test_a_non_finite_value_is_named(case):
    changes, field = NON_FINITE[case]
    with pytest.raises(DemcalError) as info:
        parse_study_config(study_dict(**changes))
    assert str(info.value).startswith(field) and "finite number" in str(info.value), str(info.value)


def test_an_implausible_density_names_the_bound_and_why():
    with pytest.raises(DemcalError, match=r"materials\.tea\.density_kg_m3: .*22590.*osmium"):
        parse_study_config(study_dict(materials=with_material(density_kg_m3=1e9)))
    with pytest.raises(DemcalError, match=r"materials\.pvc\.shear_modulus_pa: .*diamond"):
        parse_study_config(study_dict(materials=with_material("pvc", shear_modulus_pa=1e15)))


@pytest.mark.parametrize("name", ["zz\nshell touch PWNED\n#", "tea leaf", "1tea", "", "t" * 65, "tea;pvc"])
def test_material_names_follow_the_exports_rule(name):
    materials = study_dict()["materials"]
    materials[name] = materials.pop("pvc")
    with pytest.raises(DemcalError, match=r"^materials: .* is not a valid material name; use a letter"):
        parse_study_config(study_dict(materials=materials))
    with pytest.raises(DemcalError, match=r"^study\.wall_material: String should (match pattern|have at most 64)"):
        parse_study_config(study_dict(study={"wall_material": name}))


def test_valid_names_pass():
    materials = study_dict()["materials"]
    materials["PVC-2_b"] = materials.pop("pvc")
    cfg = parse_study_config(study_dict(materials=materials, factors=[
        {"name": n.replace("_pvc_", "_PVC-2_b_"), "low": lo, "high": hi} for n, lo, hi in TABLE2]))
    assert "PVC-2_b" in cfg.materials


@pytest.mark.parametrize("content, words", [
    (bytes(range(256)) * 4, "is a binary file"),
    ("name = 'caf\xe9'\n".encode("latin-1"), "is not UTF-8 text"),
    (None, "is a directory"),
    (b"[study\n", "is not valid TOML"),
])
def test_a_bad_study_toml_file_is_named(tmp_path, content, words):
    path = tmp_path / "study.toml"
    if content is None:
        path.mkdir()
    else:
        path.write_bytes(content)
    with pytest.raises(DemcalError, match=rf"^CONFIG: .*{words}"):
        load_study_config(path)
    with pytest.raises(DemcalError, match="does not exist"):
        load_study_config(tmp_path / "missing.toml")


def test_a_written_config_still_loads(tmp_path):
    cfg = load_study_config(write_toml(study_dict(), tmp_path / "study.toml"))
    assert cfg.materials["tea"].density_kg_m3 == 851.4


@pytest.mark.parametrize("address, words", [
    ("not a url", "is not HOST:PORT"), ("tcp://host", "is not HOST:PORT"), ("http://host:8786", "unknown scheme"),
    ("tcp://host:99999", "port '99999'"), ("tcp://host:port", "port 'port'"), ("tcp://a b:8786", "not a host name"),
    ("tcp://:8786", "is not HOST:PORT"), ("inproc://x", "unknown scheme"),
])
def test_a_bad_dask_address_is_named(address, words):
    with pytest.raises(DemcalError, match=rf"^--dask: .*{words}"):
        check_dask_address(address)


@pytest.mark.parametrize("address", ["tcp://scheduler:8786", "scheduler:8786", "tls://10.0.0.1:8786",
                                     "tcp://[::1]:8786", "ws://h.example.org:8787"])
def test_good_dask_addresses_pass(address):
    assert check_dask_address(address) == address
