"""User errors give one DemcalError line; the CLI prints it with exit code 2; JSON keys."""

import json
import subprocess
import sys

import numpy as np
import pytest
from doe_helpers import EXAMPLES, ROOT

from demcal.doe import Factor, fit_response_surface, plackett_burman, read_table, table_design
from demcal.errors import DemcalError

BBD = str(EXAMPLES / "paper-box-behnken.csv")


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "demcal.cli", *args], capture_output=True, text=True,
                          cwd=ROOT, timeout=120)


def test_fewer_runs_than_terms():
    d = plackett_burman([Factor(f"F{i}", 0, 1) for i in range(3)], n_runs=8)
    with pytest.raises(DemcalError, match="10 terms but the design has only 8 runs"):
        fit_response_surface(d.coded, np.ones(8), d.labels, model="quadratic")


def test_aliased_term():
    d = plackett_burman([Factor(f"F{i}", 0, 1) for i in range(3)], n_runs=12)
    with pytest.raises(DemcalError, match="aliased"):
        fit_response_surface(d.coded, np.arange(12.0), d.labels, model="quadratic")


def test_missing_and_non_numeric_columns(tmp_path):
    t = read_table(BBD)
    with pytest.raises(DemcalError, match="no column 'X9'.*columns are test, X2, X3, X5, angle"):
        t.column("X9")
    p = tmp_path / "bad.csv"
    p.write_text("X2,X3,X5,angle\n-1,-1,0,32.3\n1,-1,0,abc\n")
    with pytest.raises(DemcalError, match="data row 2 holds 'abc', not a number") as e:
        read_table(p).column("angle")
    assert e.value.field == "column angle"


def test_factor_outside_its_levels(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("# bounds: X2=0.85:0.95, X3=0.05:0.15\nX2,X3,y\n0.85,0.05,1\n0.95,0.15,2\n1.30,0.10,3\n")
    with pytest.raises(DemcalError, match="data row 3 has 1.3.*outside the factor's levels 0.85..0.95"):
        table_design(read_table(p), ["X2", "X3"])
    p.write_text("X2,X3,y\n-1,-1,1\n1,1,2\n4,0,3\n")
    with pytest.raises(DemcalError, match="outside"):
        table_design(read_table(p), ["X2", "X3"], levels="coded")


def test_bad_factor_range():
    with pytest.raises(DemcalError, match="high must be greater than low"):
        Factor("X2", 0.95, 0.85)


@pytest.mark.parametrize("args, needle", [
    (["doe", "analyze", BBD, "--factors", "X2,X9", "--response", "angle"], "no column 'X9'"),
    (["doe", "analyze", str(EXAMPLES / "paper-steepest-ascent.csv"), "--factors", "X2,X3,X5",
      "--response", "angle"], "10 terms but the design has only 5 runs"),
    (["doe", "analyze", BBD, "--factors", "X2,X3,X5", "--response", "angle", "--levels", "actual",
      "--bounds", "X2=0.85:0.95,X3=0.05:0.15,X5=0.65:0.75"], "outside the factor's levels"),
    (["lab", "properties", str(EXAMPLES / "paper-verification.csv")], "a density sheet needs"),
])
def test_cli_user_error_is_one_line_exit_2(args, needle):
    r = run_cli(*args)
    assert r.returncode == 2, r.stderr
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1, r.stderr
    assert lines[0].startswith("error:") and needle in lines[0]
    assert "Traceback" not in r.stderr + r.stdout


def test_cli_non_numeric_column(tmp_path):
    p = tmp_path / "bad.csv"
    p.write_text((EXAMPLES / "paper-box-behnken.csv").read_text().replace("33.21", "n/a"))
    r = run_cli("doe", "analyze", str(p), "--factors", "X2,X3,X5", "--response", "angle")
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "not a number" in r.stderr


def test_cli_analyze_json_keys_and_values():
    r = run_cli("doe", "analyze", BBD, "--factors", "X2,X3,X5", "--response", "angle", "--model",
                "quadratic", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert list(out["coefficients"]) == ["Intercept", "X2", "X3", "X5", "X2*X3", "X2*X5", "X3*X5",
                                         "X2^2", "X3^2", "X5^2"]
    assert [row["source"] for row in out["anova"]] == [
        "Model", "X2", "X3", "X5", "X2*X3", "X2*X5", "X3*X5", "X2^2", "X3^2", "X5^2", "Residual",
        "Lack of fit", "Pure error", "Total"]
    for row in out["anova"]:
        assert set(row) == {"source", "sum_sq", "df", "mean_sq", "f", "p"}
    assert set(out["fit"]) >= {"r2", "adj_r2", "pred_r2", "cv_percent", "adeq_precision"}
    assert f"{out['fit']['adeq_precision']:.3f}" == "12.160"
    assert "CODED" in r.stderr  # the inferred-levels message


def test_cli_main_job_prints_design_expert_table():
    r = run_cli("doe", "analyze", "examples/paper-box-behnken.csv", "--factors", "X2,X3,X5", "--response",
                "angle", "--model", "quadratic")
    assert r.returncode == 0, r.stderr
    for text in ("ANOVA for quadratic model", "Lack of fit", "0.4384", "10.80", "0.9328", "0.8465",
                 "12.160", "Actual:"):
        assert text in r.stdout


def test_cli_optimize_verify_design(tmp_path):
    r = run_cli("doe", "optimize", BBD, "--factors", "X2,X3,X5", "--response", "angle", "--target", "32.62",
                "--json")
    assert r.returncode == 0, r.stderr
    o = json.loads(r.stdout)
    assert abs(o["predicted"] - 32.62) < 0.01 and o["reachable"]
    assert 0.85 <= o["actual"]["X2"] <= 0.95
    r = run_cli("doe", "verify", str(EXAMPLES / "paper-verification.csv"), "--target", "32.62", "--json")
    v = json.loads(r.stdout)
    assert f"{v['p']:.3f}" == "0.506" and f"{v['reported_relative_error_percent']:.2f}" == "0.28"
    out = tmp_path / "pb.csv"
    r = run_cli("doe", "design", "pb", "--paper", "--seed", "1", "--response", "angle", "--out", str(out))
    assert r.returncode == 0, r.stderr
    t = read_table(out)
    assert t.n_rows == 12 and {"X1", "X6", "X1_coded", "D5", "angle"} <= set(t.header)
    r = run_cli("doe", "design", "bbd", "--factors", "X2=0.85:0.95,X3=0.05:0.15,X5=0.65:0.75", "--out",
                str(tmp_path / "bbd.csv"))
    assert r.returncode == 0 and read_table(tmp_path / "bbd.csv").n_rows == 17


def test_cli_screening_json(tmp_path):
    d = plackett_burman([Factor(f"X{i}", 0, 1) for i in range(1, 7)])
    rng = np.random.default_rng(5)
    y = 30 + 1.0 * d.coded[:, 1] + 0.6 * d.coded[:, 2] + rng.normal(0, 0.05, 12)
    p = tmp_path / "pb.csv"
    p.write_text("X1,X2,X3,X4,X5,X6,angle\n" + "\n".join(
        ",".join(f"{v:g}" for v in row) + f",{yy:.4f}" for row, yy in zip(d.coded, y)))
    r = run_cli("doe", "analyze", str(p), "--factors", "X1,X2,X3,X4,X5,X6", "--response", "angle",
                "--model", "screening", "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["ranking"][:2] == ["X2", "X3"] and out["significant"] == ["X2", "X3"]
    assert out["residual"]["df"] == 5
    x2 = next(row for row in out["rows"] if row["factor"] == "X2")
    assert x2["effect"] == pytest.approx(2.0, abs=0.1)


# --- found by probing (24 Dec): a shifted row was read silently, a ';' file named no cause, the
# sd-0 warning of `doe verify` was Python's two-line warning with a source line

def test_a_row_with_more_cells_than_the_header_is_refused(tmp_path):
    p = tmp_path / "shifted.csv"
    p.write_text("X2,X3,X5,angle\n-1,-1,0,32.3\n1,-1,0,32,9\n")  # a decimal comma: 32,9 is two cells
    with pytest.raises(DemcalError, match="data row 2 has 5 cells but the header names 4 columns"):
        read_table(p)
    ok = tmp_path / "trailing.csv"
    ok.write_text("X2,X3,X5,angle\n-1,-1,0,32.3,\n1,-1,0,32.9, \n")  # empty trailing cells (a spreadsheet's)
    assert list(read_table(ok).column("angle")) == [32.3, 32.9]


def test_a_semicolon_separated_file_is_named_as_such(tmp_path):
    p = tmp_path / "semicolons.csv"
    p.write_text("X2;X3;X5;angle\n-1;-1;0;32,3\n")
    with pytest.raises(DemcalError, match="is separated by semicolons, not commas"):
        read_table(p)


def test_cli_verify_identical_values_is_one_warning_line():
    r = run_cli("doe", "verify", "--values", "32,32,32", "--target", "32")
    lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
    assert r.returncode == 0
    assert len(lines) == 1 and lines[0].startswith("warning: --values: all 3 verification values are identical"), r.stderr


def test_cli_verify_with_a_margin_adds_the_equivalence_test_computed_by_hand():
    # the paper's five verification runs (section 3.4) against 32.62 +- 1 deg
    angles = np.array([32.21, 32.74, 32.83, 32.56, 32.33])
    assert np.allclose(read_table(EXAMPLES / "paper-verification.csv").column("angle"), angles)
    r = run_cli("doe", "verify", str(EXAMPLES / "paper-verification.csv"), "--target", "32.62", "--margin", "1",
                "--json")
    assert r.returncode == 0, r.stderr
    v = json.loads(r.stdout)
    assert f"{v['p']:.3f}" == "0.506"  # the paper's t-test is unchanged beside it
    se = angles.std(ddof=1) / np.sqrt(5)
    t_lower, t_upper = (angles.mean() - 31.62) / se, (angles.mean() - 33.62) / se  # TOST (Schuirmann 1987)
    from scipy import stats

    e = v["equivalence"]
    assert e["t_lower"] == pytest.approx(t_lower, rel=1e-9) and e["t_upper"] == pytest.approx(t_upper, rel=1e-9)
    assert e["p"] == pytest.approx(max(stats.t.sf(t_lower, 4), stats.t.cdf(t_upper, 4)), rel=1e-9)
    assert e["p"] == pytest.approx(7.424e-4, rel=1e-3) and e["decision"] == "equivalent"
    assert e["ci95"][0] == pytest.approx(angles.mean() - stats.t.ppf(0.975, 4) * se)
    # a margin smaller than the CI allows: undecided, not "not equivalent"
    r = run_cli("doe", "verify", "--values", ",".join(map(str, angles)), "--target", "32.62", "--margin", "0.2")
    assert r.returncode == 0 and "TOST vs 32.62 +- 0.2" in r.stdout and "undecided" in r.stdout, r.stdout


@pytest.mark.parametrize("args, message", [
    (("--margin", "0"), "--margin: must be a positive number of degrees"),
    (("--margin", "nan"), "--margin: must be a positive number of degrees"),
    (("--margin", "1", "--alpha", "0.5"), "--alpha: an equivalence test takes 0 < alpha < 0.5"),
])
def test_cli_verify_bad_margin_is_one_error_line(args, message):
    r = run_cli("doe", "verify", "--values", "32.1,32.9,32.5", "--target", "32.62", *args)
    assert r.returncode == 2 and r.stderr.strip().startswith("error: ") and message in r.stderr, r.stderr
    assert len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
