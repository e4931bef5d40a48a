"""Design generators against textbook structure and the paper's printed designs."""

import numpy as np
import pytest
from doe_helpers import EXAMPLES

from demcal.doe import (Factor, box_behnken, central_composite, plackett_burman, read_table,
                        steepest_ascent, table_design)
from demcal.doe.surface import model_matrix, model_terms
from demcal.errors import DemcalError

TABLE2 = [Factor("tea_tea_restitution", 0.01, 0.09, "X1"), Factor("tea_tea_static_friction", 0.8, 1.0, "X2"),
          Factor("tea_tea_rolling_friction", 0.01, 0.2, "X3"), Factor("tea_pvc_restitution", 0.01, 0.2, "X4"),
          Factor("tea_pvc_static_friction", 0.6, 0.8, "X5"), Factor("tea_pvc_rolling_friction", 0.01, 0.05, "X6")]
TABLE8 = [Factor("tea_tea_static_friction", 0.85, 0.95, "X2"), Factor("tea_tea_rolling_friction", 0.05, 0.15, "X3"),
          Factor("tea_pvc_static_friction", 0.65, 0.75, "X5")]


def test_pb_12_runs_for_six_factors_with_five_dummies():
    d = plackett_burman(TABLE2)
    assert d.n_runs == 12 and d.coded.shape == (12, 6) and d.dummy_coded.shape == (12, 5)
    full = np.column_stack([d.coded, d.dummy_coded])
    # Plackett-Burman: +/-1, balanced columns, mutually orthogonal
    assert set(np.unique(full)) == {-1.0, 1.0}
    np.testing.assert_array_equal(full.sum(axis=0), 0)
    np.testing.assert_array_equal(full.T @ full, 12 * np.eye(11))
    # actual levels are Table 2's ranges
    np.testing.assert_allclose(np.unique(d.actual[:, 1]), [0.8, 1.0])
    assert d.dummy_names == ("D1", "D2", "D3", "D4", "D5")


def test_pb_bad_run_count():
    with pytest.raises(DemcalError, match="multiple of 4"):
        plackett_burman(TABLE2, n_runs=10)


def test_bbd_three_factors_is_table9():
    d = box_behnken(TABLE8, n_center=5)
    table9 = table_design(read_table(EXAMPLES / "paper-box-behnken.csv"), ["X2", "X3", "X5"]).coded
    np.testing.assert_array_equal(d.coded, table9)
    np.testing.assert_allclose(d.actual[0], [0.85, 0.05, 0.70])


def test_bbd_four_factors():
    d = box_behnken([Factor(f"F{i}", 0, 1) for i in range(4)], n_center=3)
    assert d.n_runs == 27
    edges = d.coded[:24]
    assert np.all((edges != 0).sum(axis=1) == 2)
    pairs = {tuple(np.nonzero(r)[0]) for r in edges}
    assert len(pairs) == 6
    X = model_matrix(d.coded, model_terms(4, "quadratic"))
    assert np.linalg.matrix_rank(X) == X.shape[1]


def test_ccd_rotatable_alpha_and_rotatability():
    d = central_composite(TABLE8, alpha="rotatable", n_center=6)
    assert d.n_runs == 8 + 6 + 6
    a = np.abs(d.coded[8:14]).max()
    assert a == pytest.approx(8**0.25)  # 1.682
    # rotatable: prediction variance depends only on the distance from the centre
    P = model_terms(3, "quadratic")
    X = model_matrix(d.coded, P)
    inv = np.linalg.inv(X.T @ X)
    rng = np.random.default_rng(0)
    dirs = rng.normal(size=(20, 3))
    pts = 1.3 * dirs / np.linalg.norm(dirs, axis=1, keepdims=True)
    Z = model_matrix(pts, P)
    v = np.einsum("ij,jk,ik->i", Z, inv, Z)
    assert np.ptp(v) < 1e-10


def test_ccd_orthogonal_and_face_alpha():
    # orthogonal CCD, k = 2, one centre point: alpha = 1 (Myers & Montgomery)
    d = central_composite(TABLE8[:2], alpha="orthogonal", n_center=1)
    assert np.abs(d.coded).max() == pytest.approx(1.0)
    X = model_matrix(d.coded, model_terms(2, "quadratic"))
    Xc = X[:, 1:] - X[:, 1:].mean(axis=0)
    G = Xc.T @ Xc
    assert np.allclose(G - np.diag(np.diag(G)), 0, atol=1e-12)  # orthogonal columns
    f = central_composite(TABLE8, alpha="face")
    assert np.abs(f.coded).max() == 1.0


def test_seeded_random_run_order():
    a = box_behnken(TABLE8, seed=7)
    b = box_behnken(TABLE8, seed=7)
    c = box_behnken(TABLE8, seed=8)
    np.testing.assert_array_equal(a.run_order, b.run_order)
    assert sorted(a.run_order) == list(range(1, 18))
    assert not np.array_equal(a.run_order, c.run_order)
    assert not np.array_equal(a.run_order, np.arange(1, 18))
    np.testing.assert_array_equal(box_behnken(TABLE8).run_order, np.arange(1, 18))
    rows = a.to_rows()
    assert [r["run"] for r in rows] == list(range(1, 18))


def test_steepest_ascent_reproduces_table7_rows_2_to_5():
    table7 = read_table(EXAMPLES / "paper-steepest-ascent.csv")
    ref = np.column_stack([table7.column(c) for c in ("X2", "X3", "X5")])
    fs = [TABLE2[1], TABLE2[2], TABLE2[4]]
    d = steepest_ascent(fs, effects=[1.92, 1.59, 0.82], steps=[0.05, 0.05, 0.05], start=[0.85, 0.05, 0.65],
                        n_runs=4, hold=[TABLE2[0], TABLE2[3], TABLE2[5]])
    np.testing.assert_allclose(d.actual[:, :3], ref[1:], atol=1e-12)
    np.testing.assert_allclose(d.coded[:, 3:], 0)  # held at the middle level
    np.testing.assert_allclose(d.actual[:, 3], 0.05)


def test_steepest_box_wilson_path_follows_effects():
    fs = [Factor("A", -1, 1), Factor("B", -1, 1)]
    d = steepest_ascent(fs, effects=[2.0, -1.0], start=[0.0, 0.0], n_runs=3, base_step_coded=0.5)
    np.testing.assert_allclose(d.coded, [[0, 0], [0.5, -0.25], [1.0, -0.5]])


def test_csv_round_trip_actual_levels(tmp_path):
    d = box_behnken(TABLE8, seed=3)
    path = d.to_csv(tmp_path / "bbd.csv", response_column="angle")
    t = read_table(path)
    assert t.bounds == {"X2": (0.85, 0.95), "X3": (0.05, 0.15), "X5": (0.65, 0.75)}
    td = table_design(t, ["X2", "X3", "X5"])
    assert td.levels == "actual"
    std = t.column("std").astype(int) - 1
    np.testing.assert_allclose(td.coded, d.coded[std], atol=1e-9)
    with pytest.raises(DemcalError, match="empty"):
        t.column("angle")
