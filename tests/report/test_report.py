"""report.html of a finished study: valid HTML, every stage's table, PNGs that exist."""

from __future__ import annotations

from html.parser import HTMLParser
from pathlib import Path

import pytest

VOID = {"meta", "img", "br", "hr", "link", "input", "col", "source", "wbr"}


class StrictChecker(HTMLParser):
    """Balanced tags (void elements aside), one <html>/<head>/<body>, collects img src and tables."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.stack: list[str] = []
        self.errors: list[str] = []
        self.images: list[str] = []
        self.links: list[str] = []
        self.captions: list[str] = []
        self.tables = 0
        self.counts: dict[str, int] = {}
        self._in_caption = False

    def handle_starttag(self, tag, attrs):
        self.counts[tag] = self.counts.get(tag, 0) + 1
        attrs = dict(attrs)
        if tag == "img":
            self.images.append(attrs.get("src", ""))
            if not attrs.get("alt"):
                self.errors.append("img without alt")
        if tag == "a":
            self.links.append(attrs.get("href", ""))
        if tag == "table":
            self.tables += 1
        if tag == "caption":
            self._in_caption = True
            self.captions.append("")
        if tag not in VOID:
            self.stack.append(tag)

    def handle_endtag(self, tag):
        if tag in VOID:
            return
        if tag == "caption":
            self._in_caption = False
        if not self.stack or self.stack[-1] != tag:
            self.errors.append(f"unexpected </{tag}>, open: {self.stack[-3:]}")
        else:
            self.stack.pop()

    def handle_data(self, data):
        if self._in_caption:
            self.captions[-1] += data


@pytest.fixture(scope="module")
def report(planted_study):
    from demcal.report import build_report

    _, result, directory = planted_study
    path = build_report(directory)
    checker = StrictChecker()
    text = path.read_text()
    checker.feed(text)
    checker.close()
    return path, text, checker, result


def test_report_is_well_formed_html(report):
    path, text, checker, _ = report
    assert text.startswith("<!DOCTYPE html>")
    assert checker.errors == [] and checker.stack == []
    assert checker.counts["html"] == checker.counts["head"] == checker.counts["body"] == checker.counts["title"] == 1


def test_report_images_and_links_exist(report):
    path, _, checker, _ = report
    assert len(checker.images) >= 4  # Pareto, ascent, >= 1 response surface, verification
    for src in checker.images + [h for h in checker.links if not h.startswith(("http", "#"))]:
        file = path.parent / src
        assert file.is_file() and file.stat().st_size > 0, src
    for src in checker.images:
        assert Path(src).suffix == ".png" and (path.parent / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert any("surface-" in s for s in checker.images)  # Figure 10 analogue


def test_report_has_every_stage_table(report):
    _, text, checker, result = report
    captions = " | ".join(checker.captions)
    for expected in ("Materials", "as Table 6", "as Table 7", "as Table 8", "as Table 9", "as Table 10",
                     "Verification runs", "t-test", "Contact parameters"):
        assert expected in captions, expected
    assert "Eq. 6" in text and "Actual units" in text and "Pareto" in text
    for name, value in result.calibrated.items():
        assert name in text and f"{value:.5g}" in text


def test_report_of_a_study_stopped_after_the_screening(planted_study, tmp_path):
    """`demcal study report` on an unfinished study: the stages reached, no parameter set."""
    import shutil

    from demcal.report import build_report
    from demcal.study.store import StudyStore

    _, _, directory = planted_study
    partial = tmp_path / "partial"
    shutil.copytree(directory, partial, ignore=shutil.ignore_patterns("report.html", "figures", "calibrated*"))
    with StudyStore(partial) as store:
        store.clear_stages_after(0)  # keep the screening only
        store.set_meta("calibrated", None)
        store.set_meta("status", "running")
    path = build_report(partial)
    checker = StrictChecker()
    checker.feed(path.read_text())
    assert checker.errors == [] and checker.stack == []
    text = path.read_text()
    assert "has not finished yet" in text and "as Table 6" in text and "as Table 7" not in text
    assert all((partial / src).is_file() for src in checker.images)


@pytest.fixture(scope="module")
def surrogate_report(tmp_path_factory):
    """A finished surrogate study (planted runner) and its report."""
    from demcal.report import build_report
    from demcal.study.config import parse_study_config
    from demcal.study.study import run_study

    # the paper's Table 2 (defined here: `conftest` is another module when the whole suite runs)
    table2 = [("tea_tea_restitution", 0.01, 0.09), ("tea_tea_static_friction", 0.8, 1.0),
              ("tea_tea_rolling_friction", 0.01, 0.2), ("tea_pvc_restitution", 0.01, 0.2),
              ("tea_pvc_static_friction", 0.6, 0.8), ("tea_pvc_rolling_friction", 0.01, 0.05)]
    cfg = parse_study_config({
        "runner": "demcal.study.runners:planted_response",
        "runner_options": {"intercept": 32.0, "noise_sd": 0.4,
                           "linear": {"tea_tea_static_friction": 2.0, "tea_tea_rolling_friction": 1.5,
                                      "tea_pvc_static_friction": 0.1},
                           "interactions": {"tea_tea_static_friction*tea_tea_rolling_friction": 0.5}},
        "study": {"name": "report-surrogate", "seed": 4},
        "materials": {"tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
                      "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45}},
        "target": {"angle_deg": 32.62},
        "factors": [{"name": n, "low": lo, "high": hi} for n, lo, hi in table2],
        "strategy": {"name": "surrogate", "max_runs": 50, "batch": 2},
        "verification": {"margin_deg": 1.0},
    })
    directory = tmp_path_factory.mktemp("surrogate-report") / "study"
    result = run_study(cfg, directory, inline=True)
    path = build_report(directory)
    checker = StrictChecker()
    text = path.read_text()
    checker.feed(text)
    checker.close()
    return path, text, checker, result


def test_surrogate_report_shows_the_sequence_the_gp_maps_and_both_tests(surrogate_report):
    path, text, checker, result = surrogate_report
    assert checker.errors == [] and checker.stack == []
    captions = " | ".join(checker.captions)
    for expected in ("Run sequence (which point, why)", "Length scales", "Uncertainty of the calibrated set",
                     "Equivalence test (TOST)", "(decides verified)", "t-test against the physical angle",
                     "Contact parameters", "as Table 6"):
        assert expected in captions, expected
    for absent in ("as Table 7", "as Table 9", "as Table 10"):  # the paper's stages did not run
        assert absent not in captions
    assert any("surrogate-sequence" in s for s in checker.images)
    maps = [s for s in checker.images if "/gp-" in s]
    assert len(maps) == len(result.calibration.uncertainty["contour_ranges"]) * (
        len(result.calibration.uncertainty["contour_ranges"]) - 1) // 2 and maps
    assert any("verification-ci" in s for s in checker.images)
    for src in checker.images:
        assert (path.parent / src).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    # the run sequence table has a row per run with its reason; the seed sd and the 95 % CI are quoted
    assert text.count("the calibration candidate") >= 1 and "measured by repeated settings" in text
    assert "Estimated seed sd" in text and "95 % CI of the mean" in text
    assert "Gaussian-process calibration" in text and "Range along the target contour" in text
    for name, value in result.calibrated.items():
        assert f"{value:.5g}" in text


def test_paper_report_keeps_its_sections_and_adds_the_equivalence_table(report):
    _, text, checker, _ = report
    captions = " | ".join(checker.captions)
    assert "Equivalence test (TOST)" in captions and "t-test against the physical angle (the paper's) (decides verified)" in captions
    assert "5. Verification (5 runs at the optimum)" in text and "Gaussian-process surrogate" not in text
