"""Eq. 1-4 of the seed paper from bench readings, checked by hand-worked numbers."""

import json
import math
import os
import statistics
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from demcal.errors import DemcalError
from demcal.lab import (elastic_modulus, poisson_ratio, properties_from_csv, read_lab_csv, shear_modulus,
                        true_density)

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def test_eq1_true_density_hand_value():
    # 3.00 g displacing 3.52 mL: 3.00e-3 kg / 3.52e-6 m^3 = 852.27 kg/m^3
    rho = true_density(3.00e-3, 50.0e-6, 53.52e-6)
    assert rho == pytest.approx(852.2727, rel=1e-6)


def test_eq2_to_eq4_hand_values():
    # stem d0 1.5 mm, l0 3 mm, 5.44 N at 1 mm shortening, diameter +0.2 mm
    area = math.pi * 1.5e-3**2 / 4  # 1.767e-6 m^2
    e = elastic_modulus(5.44, area, 1.0 / 3.0)
    assert e == pytest.approx(5.44 / (1.76715e-6 / 3), rel=1e-5)  # 9.235 MPa
    mu = poisson_ratio(1.0e-3, 3.0e-3, 0.2e-3, 1.5e-3)
    assert mu == pytest.approx((0.2 / 1.5) / (1.0 / 3.0))  # 0.4
    # the paper's own figures: E 9.24 MPa, mu 0.4 -> G 3.3 MPa
    assert shear_modulus(9.24e6, 0.4) == pytest.approx(3.3e6)


def test_density_sheet_per_row_and_summary():
    r = read_lab_csv(EXAMPLES / "lab-density.csv")
    lines = [ln.split(",") for ln in (EXAMPLES / "lab-density.csv").read_text().splitlines()
             if ln and not ln.startswith("#")][1:]
    by_hand = [float(m) / 1000 / ((float(v1) - float(v0)) * 1e-6) for _, m, v0, v1 in lines]
    np.testing.assert_allclose(r.density_kg_m3, by_hand, rtol=1e-12)
    assert r.density.count == 10
    assert r.density.mean == pytest.approx(statistics.mean(by_hand))
    assert r.density.sd == pytest.approx(statistics.stdev(by_hand))  # sample sd (n - 1)


def test_example_sheets_land_near_the_paper():
    p = properties_from_csv([EXAMPLES / "lab-density.csv", EXAMPLES / "lab-compression.csv"])
    assert p.density.mean == pytest.approx(851.4, rel=0.01)
    assert p.elastic_modulus.mean == pytest.approx(9.24e6, rel=0.05)
    assert p.poisson_ratio.mean == pytest.approx(0.4, abs=0.02)
    assert p.shear_modulus.mean == pytest.approx(3.3e6, rel=0.05)
    assert p.elastic_modulus.count == 10


def test_compression_first_row_by_hand():
    r = read_lab_csv(EXAMPLES / "lab-compression.csv")
    row = [ln.split(",") for ln in (EXAMPLES / "lab-compression.csv").read_text().splitlines()
           if ln and not ln.startswith("#")][1]
    d0, l0, f, dl, dd = (float(v) for v in row[1:])
    e = f / (math.pi * d0**2 / 4) / (dl / l0) * 1e6  # N/mm^2 -> Pa
    mu = (dd / d0) / (dl / l0)
    assert r.elastic_modulus_pa[0] == pytest.approx(e, rel=1e-12)
    assert r.poisson_ratio[0] == pytest.approx(mu, rel=1e-12)
    assert r.shear_modulus_pa[0] == pytest.approx(e / (2 * (1 + mu)), rel=1e-12)


def test_bad_readings(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("sample,mass_g,water_volume_ml,total_volume_ml\n1,3.0,50.0,53.5\n2,3.0,50.0,49.0\n")
    with pytest.raises(DemcalError, match="data row 2.*must exceed the water volume"):
        read_lab_csv(p)
    p.write_text("sample,mass_g,water_volume_ml\n1,3.0,50.0\n")
    with pytest.raises(DemcalError, match="a density sheet needs mass_g"):
        read_lab_csv(p)
    p.write_text("diameter_mm,length_mm,force_n,length_change_mm,diameter_change_mm\n1.5,3,5,1,0.9\n")
    with pytest.raises(DemcalError, match="Poisson's ratio"):
        read_lab_csv(p)


def test_cli_properties_json():
    r = subprocess.run([sys.executable, "-m", "demcal.cli", "lab", "properties", "examples/lab-density.csv",
                        "examples/lab-compression.csv", "--json"], capture_output=True, text=True, cwd=ROOT,
                       timeout=120)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert set(out) == {"density_kg_m3", "elastic_modulus_pa", "shear_modulus_pa", "poisson_ratio"}
    assert out["density_kg_m3"]["count"] == 10
    assert out["elastic_modulus_pa"]["mean"] == pytest.approx(9.24e6, rel=0.05)


def test_to_material_for_the_engine():
    dem = pytest.importorskip("demcal.dem")
    if not hasattr(dem, "Material"):
        pytest.skip("demcal.dem.Material not available yet")
    p = properties_from_csv([EXAMPLES / "lab-density.csv", EXAMPLES / "lab-compression.csv"])
    m = p.to_material("tea")
    assert m.density == p.density.mean and m.shear_modulus == p.shear_modulus.mean
    assert m.poisson_ratio == p.poisson_ratio.mean
    with pytest.raises(DemcalError, match="needs density and compression"):
        properties_from_csv(EXAMPLES / "lab-density.csv").to_material()


DENSITY_HEADER = "sample,mass_g,water_volume_ml,total_volume_ml\n"


@pytest.mark.parametrize("row, needle", [
    ("1,1e308,20,21", "denser than osmium"),                 # density overflows to inf
    ("1,1.15,20,20.0000000000001", "denser than osmium"),   # V1 - V0 = 1e-13 mL -> 1.1e16 kg/m^3
    ("1,1.15,-20,21", "water volume before the leaves"),    # a negative V0
    ("1,1.15,0,21", "water volume before the leaves"),      # no water at all
])
def test_impossible_density_readings_are_errors(tmp_path, row, needle):
    p = tmp_path / "d.csv"
    p.write_text(DENSITY_HEADER + "1,3.0,50.0,53.5\n" + row.replace("1,", "2,", 1) + "\n")
    with pytest.raises(DemcalError, match=needle) as info:
        read_lab_csv(p)
    assert "data row 2" in str(info.value)


def test_implausible_but_possible_density_is_a_warning(tmp_path):
    from demcal.errors import DemcalWarning

    p = tmp_path / "d.csv"
    p.write_text(DENSITY_HEADER + "1,11.5,20,21\n")  # 11 500 kg/m^3: lead, not a leaf (mass in mg?)
    with pytest.warns(DemcalWarning, match="11500 kg/m\\^3.*range of agricultural materials"):
        r = read_lab_csv(p)
    assert r.density.mean == pytest.approx(11500.0)


def test_duplicated_column_and_binary_sheet_are_errors(tmp_path):
    p = tmp_path / "d.csv"
    p.write_text("sample,mass_g,mass_g,water_volume_ml,total_volume_ml\n1,1,1.15,20,20.1\n")
    with pytest.raises(DemcalError, match="'mass_g' more than once"):
        read_lab_csv(p)
    p.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(DemcalError, match="binary file"):
        read_lab_csv(p)
    with pytest.raises(DemcalError, match="is a directory"):
        read_lab_csv(tmp_path)


def test_stiffer_than_diamond_is_an_error(tmp_path):
    p = tmp_path / "c.csv"
    p.write_text("diameter_mm,length_mm,force_n,length_change_mm,diameter_change_mm\n1.5,3,1e300,0.1,0.01\n")
    with pytest.raises(DemcalError, match="stiffer than diamond"):
        read_lab_csv(p)


def test_one_reading_prints_no_nan_spread(tmp_path):
    # one repeat: the sample sd (n - 1) is undefined; JSON says null, the table said "nan"
    (tmp_path / "d.csv").write_text("mass_g,water_volume_ml,total_volume_ml\n5.1,50,56\n")
    r = subprocess.run([sys.executable, "-m", "demcal.cli", "lab", "properties", str(tmp_path / "d.csv")],
                       capture_output=True, text=True, cwd=ROOT, timeout=120, env={**os.environ, "COLUMNS": "200"})
    assert r.returncode == 0, r.stderr
    assert "nan" not in r.stdout.lower()
    assert "n/a" in r.stdout and "one reading has no spread" in r.stdout
    assert "850" in r.stdout  # 5.1 g / 6 mL, Eq. 1
    r = subprocess.run([sys.executable, "-m", "demcal.cli", "lab", "properties", str(tmp_path / "d.csv"), "--json"],
                       capture_output=True, text=True, cwd=ROOT, timeout=120)
    assert json.loads(r.stdout)["density_kg_m3"] == {"mean": pytest.approx(850.0), "sd": None, "count": 1}
