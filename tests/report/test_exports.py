"""Exports of a calibrated set, checked against the seed paper's numbers and the formats' rules."""

from __future__ import annotations

import csv
import io
import json
import math
import re
import shutil
import subprocess
import tomllib

import numpy as np
import pytest

from demcal.errors import DemcalError
from demcal.report.exports import ParameterSet, to_edem_csv, to_json, to_liggghts, to_toml, write_exports

# Table 2 intrinsic parameters; the paper's optimum (section 3.4) and middle levels of the others.
MATERIALS = {"tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
             "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45}}
PAPER_SET = {"tea_tea_restitution": 0.05, "tea_tea_static_friction": 0.865, "tea_tea_rolling_friction": 0.067,
             "tea_pvc_restitution": 0.105, "tea_pvc_static_friction": 0.737, "tea_pvc_rolling_friction": 0.03}


@pytest.fixture
def params():
    return ParameterSet.from_study(MATERIALS, PAPER_SET, ["tea_tea_static_friction"])


def test_youngs_modulus_matches_the_paper(params):
    # section 2.3: E = 9.24 MPa with G = 3.3 MPa and nu = 0.4
    assert params.youngs_modulus("tea") == pytest.approx(9.24e6)


def test_toml_and_json_round_trip(params):
    data = tomllib.loads(to_toml(params))
    assert data["interactions"] == PAPER_SET
    assert data["materials"]["tea"] == MATERIALS["tea"]
    assert json.loads(to_json(params))["parameters"] == PAPER_SET


def test_edem_csv_has_materials_and_interactions(params):
    rows = list(csv.DictReader(io.StringIO(to_edem_csv(params))))
    tea = next(r for r in rows if r["Type"] == "Material" and r["Material"] == "tea")
    assert float(tea["Shear Modulus (Pa)"]) == 3.3e6 and float(tea["Poisson's Ratio"]) == 0.4
    pair = next(r for r in rows if r["Type"] == "Interaction" and r["Material 2"] == "pvc")
    assert float(pair["Coefficient of Static Friction"]) == 0.737
    assert float(pair["Coefficient of Rolling Friction"]) == 0.03


def parse_fix(text: str, keyword: str) -> list[float]:
    line = next(l for l in text.splitlines() if keyword + " " in l and l.startswith("fix"))
    words = line.split()
    i = words.index(keyword)
    if words[i + 1] == "peratomtypepair":
        n = int(words[i + 2])
        values = [float(w) for w in words[i + 3:]]
        assert len(values) == n * n
        return values
    assert words[i + 1] == "peratomtype"
    return [float(w) for w in words[i + 2:]]


def test_liggghts_snippet_matrices(params):
    text = to_liggghts(params)
    assert parse_fix(text, "youngsModulus") == pytest.approx([9.24e6, 5.22e10])
    assert parse_fix(text, "poissonsRatio") == [0.4, 0.45]
    friction = parse_fix(text, "coefficientFriction")
    assert friction[0] == 0.865 and friction[1] == friction[2] == 0.737  # symmetric tea-pvc
    rolling = parse_fix(text, "coefficientRollingFriction")
    # cdt's lever is R* = R/2 between equal spheres (tea-tea doubled), R against the wall (tea-pvc as is)
    assert rolling[0] == pytest.approx(2 * 0.067) and rolling[1] == rolling[2] == 0.03
    restitution = parse_fix(text, "coefficientRestitution")
    assert restitution[:3] == [0.05, 0.105, 0.105]
    # LIGGGHTS refuses e <= 0.05: the snippet says so
    assert "WARNING" in text and "tea-tea = 0.05" in text
    assert "1 = tea, 2 = pvc" in text


# --- every export loads back; names cannot inject commands; the cdt conversion in LIGGGHTS itself ---

# the only commands the snippet may hold: the five material fixes
ALLOWED_COMMAND = re.compile(r"fix m[1-5] all property/global (youngsModulus|poissonsRatio) peratomtype( \S+)+"
                             r"|fix m[3-5] all property/global (coefficientRestitution|coefficientFriction|"
                             r"coefficientRollingFriction) peratomtypepair \d+( \S+)+")


def commands(snippet: str) -> list[str]:
    return [line for line in snippet.splitlines() if line.strip() and not line.lstrip().startswith("#")]


def test_every_export_loads_back(tmp_path, params):
    files = write_exports(params, tmp_path / "exports")
    assert set(files) == {"toml", "json", "edem_csv", "liggghts"}
    toml = tomllib.loads(files["toml"].read_text())
    assert toml["interactions"] == PAPER_SET and toml["materials"] == MATERIALS
    assert toml["calibrated"] == ["tea_tea_static_friction"]
    data = json.loads(files["json"].read_text())
    assert data["parameters"] == PAPER_SET and data["materials"] == MATERIALS
    assert data["rolling_model"] == "A" and data["wall_materials"] == ["pvc"]
    rows = list(csv.DictReader(io.StringIO(files["edem_csv"].read_text())))
    assert {(r["Type"], r["Material"], r["Material 2"]) for r in rows} == {
        ("Material", "tea", ""), ("Material", "pvc", ""), ("Interaction", "tea", "tea"), ("Interaction", "tea", "pvc")}
    for r in rows:
        if r["Type"] == "Interaction":
            key = f"{r['Material']}_{r['Material 2']}_"
            assert float(r["Coefficient of Rolling Friction"]) == PAPER_SET[key + "rolling_friction"]
    snippet = files["liggghts"].read_text()
    assert all(ALLOWED_COMMAND.fullmatch(line) for line in commands(snippet)), commands(snippet)
    assert len(commands(snippet)) == 5
    assert not list((tmp_path / "exports").glob(".*"))  # no temporary files left


@pytest.mark.parametrize("bad", ["zz\nshell touch PWNED\n#", "tea pvc", "1tea", "tea]\n[x", "t\u00e9a", "", "a;b"])
def test_material_names_that_could_inject_are_refused(bad):
    materials = {bad: MATERIALS["tea"], "pvc": MATERIALS["pvc"]}
    with pytest.raises(DemcalError, match="not a valid name") as info:
        ParameterSet.from_study(materials, {"pvc_pvc_static_friction": 0.5})
    assert "[A-Za-z][A-Za-z0-9_-]*" in str(info.value)
    with pytest.raises(DemcalError, match="not a valid name"):
        ParameterSet.from_study(MATERIALS, {f"{bad}_pvc_static_friction": 0.5})


def test_notes_with_newlines_stay_comments_and_toml_stays_valid(params):
    hostile = ParameterSet.from_study(MATERIALS, PAPER_SET, ["tea_tea_static_friction"],
                                      notes=("study zz\nshell touch PWNED\n[materials.evil]\nx = 1",))
    text = to_toml(hostile)
    data = tomllib.loads(text)
    assert set(data["materials"]) == {"tea", "pvc"}  # the note did not open a table
    assert all(line.startswith("#") for line in text.splitlines() if "PWNED" in line)
    snippet = to_liggghts(hostile)
    assert all(ALLOWED_COMMAND.fullmatch(line) for line in commands(snippet))


def test_material_names_with_underscores_find_their_pair():
    materials = {"maize_stalk": MATERIALS["tea"], "steel": MATERIALS["pvc"]}
    p = ParameterSet.from_study(materials, {"maize_stalk_maize_stalk_static_friction": 0.6,
                                            "maize_stalk_steel_rolling_friction": 0.02})
    assert p.interactions == {("maize_stalk", "maize_stalk"): {"static_friction": 0.6},
                              ("maize_stalk", "steel"): {"rolling_friction": 0.02}}
    assert p.wall_materials == ("steel",)


def test_non_finite_values_are_refused(params):
    bad = dict(MATERIALS, tea=dict(MATERIALS["tea"], density_kg_m3=math.inf))
    with pytest.raises(DemcalError, match="finite") as info:
        ParameterSet.from_study(bad, PAPER_SET)
    assert info.value.field == "materials.tea.density_kg_m3"
    with pytest.raises(DemcalError, match="finite"):
        ParameterSet.from_study(MATERIALS, dict(PAPER_SET, tea_pvc_static_friction=math.nan))


def test_cdt_values_are_not_converted_twice():
    p = ParameterSet.from_study(MATERIALS, PAPER_SET, rolling_model="cdt")
    assert parse_fix(to_liggghts(p), "coefficientRollingFriction")[0] == 0.067


LIGGGHTS = shutil.which("liggghts") or shutil.which("lmp_auto")
GRAVITY = 9.81
RADIUS = 1e-3
OMEGA0 = 50.0

SPIN_DATA = """LIGGGHTS data file: spinning spheres (demcal export test)

3 atoms
2 atom types

-0.01 0.02 xlo xhi
-0.01 0.01 ylo yhi
-0.006 0.02 zlo zhi

Atoms

1 1 0.002 851.4 0 0 0.001
2 1 0.002 851.4 0 0 0.003
3 1 0.002 851.4 0.01 0 -0.004

Velocities

1 0 0 0 0 0 0
2 0 0 0 {w} 0 0
3 0 0 0 {w} 0 0
"""

SPIN_DECK = """atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
hard_particles yes
read_data spin.data
include calibrated-liggghts.in
pair_style gran model hertz tangential history rolling_friction cdt
pair_coeff * *
timestep 5e-6
neighbor 0.0002 bin
neigh_modify delay 0
fix gravi all gravity {g} vector 0.0 0.0 -1.0
fix floor all wall/gran model hertz tangential history rolling_friction cdt primitive type 2 zplane -0.005
group resting id 1
group free id 2 3
fix frz resting freeze
fix integr free nve/sphere
dump d all custom 100 omega.dump id omegax
run 16000
"""


def read_omega(path) -> tuple[np.ndarray, np.ndarray]:
    """Steps and omega_x (per atom id 1..3) from a LAMMPS custom dump with columns id omegax."""
    steps, omega, lines, i = [], [], path.read_text().splitlines(), 0
    while i < len(lines):
        if lines[i].startswith("ITEM: TIMESTEP"):
            n = int(lines[i + 3])
            rows = sorted((int(a), float(b)) for a, b in (ln.split() for ln in lines[i + 9:i + 9 + n]))
            steps.append(int(lines[i + 1]))
            omega.append([w for _, w in rows])
            i += 9 + n
        else:
            i += 1
    return np.array(steps), np.array(omega)


@pytest.mark.skipif(LIGGGHTS is None, reason="LIGGGHTS is not installed here (.ci/run installs Debian's liggghts)")
def test_exported_snippet_runs_in_liggghts_and_gives_type_a_rolling_resistance(tmp_path):
    """The exported snippet, included as is in a LIGGGHTS 3.8 deck with `rolling_friction cdt`: a
    sphere spinning on a resting equal sphere, and one spinning on a wall (tea-pvc), both without
    sliding friction. EDEM type A (the calibration's law) decelerates both spins at
    mu_r m g R / I = 2.5 mu_r g / R with the calibrated mu_r; LIGGGHTS must do the same with the
    exported coefficients (without the cdt conversion the sphere pair would spin down at half that)."""
    calibrated = dict(PAPER_SET, tea_tea_restitution=0.3, tea_pvc_restitution=0.3,  # LIGGGHTS: e > 0.05
                      tea_tea_static_friction=0.0, tea_pvc_static_friction=0.0)     # pure rolling resistance
    (tmp_path / "calibrated-liggghts.in").write_text(to_liggghts(ParameterSet.from_study(MATERIALS, calibrated)))
    (tmp_path / "spin.data").write_text(SPIN_DATA.format(w=OMEGA0))
    (tmp_path / "in.spin").write_text(SPIN_DECK.format(g=GRAVITY))
    run = subprocess.run([LIGGGHTS, "-in", "in.spin", "-echo", "none", "-log", "log.liggghts"], cwd=tmp_path,
                         capture_output=True, text=True, timeout=300, env={"OMP_NUM_THREADS": "1", "PATH": "/usr/bin:/bin"})
    log = run.stdout + run.stderr
    assert run.returncode == 0 and "ERROR" not in log, log[-3000:]
    steps, omega = read_omega(tmp_path / "omega.dump")
    t = steps * 5e-6
    for atom, pair in ((1, "tea_tea_rolling_friction"), (2, "tea_pvc_rolling_friction")):
        w = omega[:, atom]
        spinning_down = (w < 0.9 * OMEGA0) & (w > 0.1 * OMEGA0)
        assert spinning_down.sum() > 20, (pair, w)
        slope = np.polyfit(t[spinning_down], w[spinning_down], 1)[0]
        # EDEM type A on a sphere at rest under its weight: d omega/dt = -mu_r m g R / (2/5 m R^2)
        expected = -2.5 * PAPER_SET[pair] * GRAVITY / RADIUS
        assert slope == pytest.approx(expected, rel=0.02), (pair, slope, expected)
