"""`demcal doe design` prints a run sheet a person can read in an 80-column terminal."""

import csv
import os
import subprocess
import sys

import pytest
from doe_helpers import ROOT

PAPER_NAMES = ["tea_tea_restitution", "tea_tea_static_friction", "tea_tea_rolling_friction",
               "tea_pvc_restitution", "tea_pvc_static_friction", "tea_pvc_rolling_friction"]


def design(tmp_path, *args, columns=80):
    env = dict(os.environ, COLUMNS=str(columns), NO_COLOR="1")
    r = subprocess.run([sys.executable, "-m", "demcal.cli", "doe", "design", *args], capture_output=True, text=True,
                       cwd=tmp_path, env=env, timeout=120)
    assert r.returncode == 0, r.stderr
    return r.stdout


def run_sheet(path):
    lines = [line for line in path.read_text().splitlines() if not line.startswith("#")]
    return list(csv.DictReader(lines))


def table_rows(out):
    """The printed table's body rows (they start with the std and run numbers), split on spaces."""
    rows = []
    for line in out.splitlines():
        cells = line.split()
        if len(cells) > 2 and cells[0].isdigit() and cells[1].isdigit():
            rows.append(cells)
    return rows


def readable(out, width=80):
    assert "…" not in out, out  # no header or cell cut short
    assert max(len(line) for line in out.splitlines()) <= width, out


def test_paper_plackett_burman_reads_at_80_columns(tmp_path):
    out = design(tmp_path, "pb", "--paper", "--seed", "1", "--response", "angle", "--out", "pb.csv")
    readable(out)
    header = next(line.split() for line in out.splitlines() if line.split()[:2] == ["std", "run"])
    assert header == ["std", "run", "X1", "X2", "X3", "X4", "X5", "X6", "coded", "X1..X6"]
    sheet = run_sheet(tmp_path / "pb.csv")
    printed = table_rows(out)
    assert len(printed) == len(sheet) == 12
    for cells, row in zip(printed, sheet):  # both in run order
        assert cells[:2] == [row["std"], row["run"]]
        assert [float(c) for c in cells[2:8]] == [float(row[f"X{j}"]) for j in range(1, 7)]
        signs = ["+" if float(row[f"X{j}_coded"]) > 0 else "-" for j in range(1, 7)]
        assert cells[8:14] == signs
    # the legend names every factor with the level each sign stands for
    for j, (name, low, high) in enumerate(zip(PAPER_NAMES, (0.01, 0.8, 0.01, 0.01, 0.6, 0.01),
                                              (0.09, 1, 0.2, 0.2, 0.8, 0.05)), 1):
        assert f"X{j}  {name}: - = {low:g}, + = {high:g}" in out


def test_long_factor_names_become_letters_with_a_legend(tmp_path):
    bounds = (0.01, 0.09), (0.8, 1.0), (0.01, 0.2), (0.01, 0.2), (0.6, 0.8), (0.01, 0.05)
    factors = ",".join(f"{n}={lo}:{hi}" for n, (lo, hi) in zip(PAPER_NAMES, bounds))
    out = design(tmp_path, "pb", "--factors", factors)
    readable(out)
    header = next(line.split() for line in out.splitlines() if line.split()[:2] == ["std", "run"])
    assert header[:8] == ["std", "run", "A", "B", "C", "D", "E", "F"]
    for letter, name in zip("ABCDEF", PAPER_NAMES):
        assert f"  {letter}  {name}: -" in out


def test_many_factors_fall_back_to_the_signs(tmp_path):
    factors = ",".join(f"{c}=0:1" for c in "ABCDEFGHJKLMNOP")  # 15 factors, 20 runs
    out = design(tmp_path, "pb", "--runs", "20", "--factors", factors, "--out", "pb.csv")
    readable(out)
    sheet = run_sheet(tmp_path / "pb.csv")
    printed = table_rows(out)
    for cells, row in zip(printed, sheet):
        signs = ["+" if float(row[f"{c}_coded"]) > 0 else "-" for c in "ABCDEFGHJKLMNOP"]
        assert cells[2:17] == signs
    assert "D1, D2, D3, D4: the unused Plackett-Burman columns" in out


@pytest.mark.parametrize("kind", ["bbd", "ccd", "steepest"])
def test_other_designs_keep_every_level_in_its_column_when_it_fits(tmp_path, kind):
    out = design(tmp_path, kind, "--paper")
    readable(out)
    assert "X2 coded" in out and "X5 coded" in out
    assert "X2  tea_tea_static_friction: -" in out


def test_a_wide_terminal_gets_the_full_sheet(tmp_path):
    out = design(tmp_path, "pb", "--paper", columns=200)
    assert "…" not in out and "X1 coded" in out and "D5" in out
