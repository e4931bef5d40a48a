"""The report's Design-Expert diagnostics, verdict label and captions (issue 13 item 5): each check fails
if a figure, the label or a source went missing, and the figures are checked against the numbers."""

from __future__ import annotations

import copy
import re

import numpy as np
import pytest


@pytest.fixture(scope="module")
def built(planted_study):
    from demcal.report import build_report

    _, result, directory = planted_study
    path = build_report(directory)
    return path, path.read_text(), result, directory


def _figure(text: str, name: str) -> str:
    m = re.search(r'<img src="([^"]*' + re.escape(name) + r'[^"]*)"', text)
    assert m, f"no figure {name} in the report"
    return m.group(1)


@pytest.mark.parametrize("name", ["diagnostic-residuals-vs-predicted", "diagnostic-predicted-vs-actual",
                                  "diagnostic-normal-plot", "contour-"])
def test_the_four_diagnostic_plots_are_in_the_report(built, name):
    path, text, _, _ = built
    src = _figure(text, name)
    assert (path.parent / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "Diagnostics of the fit" in text and "Contour plots of the fitted surface" in text


def test_one_contour_per_factor_pair_with_the_target_and_the_optimum(built):
    from demcal.study.store import StudyStore

    path, text, _, directory = built
    with StudyStore(directory, read_only=True) as store:
        stages = {s["name"]: s for s in store.stages()}
    labels = stages["box_behnken"]["analysis"]["factors"]
    n = len(labels)
    assert len(re.findall(r'<img src="figures/contour-', text)) == n * (n - 1) // 2
    assert "the target contour (32.62&deg;)" in text and "star: the optimum" in text


def test_residuals_are_the_runs_minus_the_fitted_equation(built):
    """The diagnostics' residuals come from the stored fit: at a Box-Behnken design they sum to ~0
    (least squares with an intercept) and match y - X b for the coded equation."""
    from demcal.report.figures import evaluate_polynomial
    from demcal.study.store import StudyStore

    _, _, _, directory = built
    with StudyStore(directory, read_only=True) as store:
        box = {s["name"]: s for s in store.stages()}["box_behnken"]
    an = box["analysis"]
    runs = [r for r in box["runs"] if r["angle_deg"] is not None]
    resid = [r["angle_deg"] - float(evaluate_polynomial(an["coefficients"], {k: np.asarray(r["coded"][k])
                                                                              for k in an["factors"]})) for r in runs]
    assert abs(sum(resid)) < 1e-6 * len(resid)
    # ANOVA's residual sum of squares is the same residuals squared
    residual_ss = next(r["sum_sq"] for r in an["anova"] if r["source"].lower().startswith("resid"))
    assert sum(e * e for e in resid) == pytest.approx(residual_ss, rel=1e-6)


def _verdict(text: str) -> str:
    m = re.search(r'<p class="verdict (ok|bad)" id="verdict"><b>([^<]*)</b>(.*?)</p>', text, re.S)
    assert m, "no verdict label"
    return m.group(1), m.group(2), m.group(3)


def test_the_verdict_label_says_verified_or_not_with_margin_and_ci(built):
    _, text, result, _ = built
    css, label, rest = _verdict(text)
    assert label == ("verified" if result.verified else "NOT verified")
    assert css == ("ok" if result.verified else "bad")
    assert "&plusmn;" in rest and "(margin)" in rest and "95 % CI of the mean" in rest
    # and once more at the top, over the calibrated set
    top = re.search(r'<p class="summary (ok|bad)"><b>([^<]*)</b>', text)
    assert top and top.groups() == (css, label) and text.index(top.group(0)) < text.index("Contact parameters")


def test_a_failed_verification_reads_not_verified_everywhere(planted_study, tmp_path):
    """The same study with its verification runs moved 5 deg off the target: the label, its colour and
    the decisions list all say NOT verified (the decision used to read 'verification - verified')."""
    import shutil

    from demcal.report import build_report
    from demcal.study.store import StudyStore

    _, _, directory = planted_study
    copy_dir = tmp_path / "study"
    shutil.copytree(directory, copy_dir, ignore=shutil.ignore_patterns("figures", "report.html"))
    with StudyStore(copy_dir) as store:
        stages = {s["name"]: s for s in store.stages()}
        v = copy.deepcopy(stages["verification"])
        v["verified"] = False
        v["values_deg"] = [x + 5.0 for x in v["values_deg"]]
        for d in v["decisions"]:
            if d["what"] == "verified":
                d["value"], d["reason"] = False, "planted failure"
        payload = {k: val for k, val in v.items() if k not in ("name", "position", "status", "updated_at")}
        store.save_stage("verification", v["position"], v["status"], payload)
    text = build_report(copy_dir).read_text()
    css, label, _ = _verdict(text)
    assert (css, label) == ("bad", "NOT verified")
    assert '<p class="summary bad"><b>NOT verified</b>' in text
    assert "verification &ndash; NOT verified" in text and "verification &ndash; verified" not in text


def test_the_materials_caption_names_each_source(built):
    _, text, _, _ = built
    assert "Table 2 of the seed paper for tea and PVC" not in text  # the old blanket caption
    # the planted study gives both materials in its config: tea as Table 2, PVC as Table 2
    assert "the study config&#39;s [materials.tea]; = Table 2 of the seed paper" in text or \
           "the study config's [materials.tea]; = Table 2 of the seed paper" in text
