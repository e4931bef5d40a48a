"""Build report.html of a study directory from its store (jinja2 template + matplotlib PNGs)."""

from __future__ import annotations

import datetime as _dt
import math

import numpy as np
from pathlib import Path
from typing import Any

from demcal.dem.materials import PAPER_FACTOR_NAMES, contact_parameter_title
from demcal.errors import DemcalError
from demcal.report import figures
from demcal.report.exports import ParameterSet, to_liggghts, write_exports

# Human names of the paper's parameters (Table 2); other pairs get theirs from contact_parameter_title.
PARAMETER_TITLES = {name: contact_parameter_title(name) for name in PAPER_FACTOR_NAMES}


def _fmt(value: Any, digits: int = 4) -> str:
    if value is None:
        return "--"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if not math.isfinite(value):
            return "--"
        return f"{value:.{digits}g}"
    return str(value)


def _fmt_p(p: Any) -> str:
    """p as Design-Expert prints it (4 decimals, '< 0.0001' below)."""
    from markupsafe import Markup

    if p is None or (isinstance(p, float) and not math.isfinite(p)):
        return ""
    return Markup("&lt; 0.0001") if p < 1e-4 else f"{p:.4f}"


def _stars(p: Any) -> str:
    if p is None or not isinstance(p, (int, float)) or not math.isfinite(p):
        return ""
    return "**" if p < 0.01 else "*" if p < 0.05 else ""


def _env():
    from jinja2 import Environment, PackageLoader, StrictUndefined, select_autoescape

    env = Environment(loader=PackageLoader("demcal.report", "templates"), autoescape=select_autoescape(["html", "j2"]),
                      undefined=StrictUndefined, trim_blocks=True, lstrip_blocks=True)
    env.filters["fmt"] = _fmt
    env.filters["fmt_p"] = _fmt_p
    env.filters["stars"] = _stars
    return env


def build_report(study_dir: str | Path) -> Path:
    """Write report.html (+ figures/, exports) for the study in `study_dir`; return its path."""
    from demcal.study.store import STORE_NAME, StudyStore, count_runs

    study_dir = Path(study_dir)
    if not (study_dir / STORE_NAME).is_file():
        raise DemcalError(f"{study_dir} holds no study ({STORE_NAME} missing); give the --dir of a `demcal calibrate` run",
                          field="DIR")
    with StudyStore(study_dir, read_only=True) as store:
        stages = {s["name"]: s for s in store.stages()}
        meta = dict(store.iter_meta())
        runs, _ = store.result_runs()  # not an earlier config's runs left in the store
        counts = count_runs(runs)
    config = meta.get("config", {})
    _restore_factor_order(stages, meta, [f["name"] for f in config.get("factors", [])])
    fig_dir = study_dir / "figures"
    fig_dir.mkdir(exist_ok=True)
    figs: dict[str, str] = {}
    alpha = config.get("screening", {}).get("alpha", 0.05)

    screening = stages.get("screening")
    if screening:
        rows = screening["analysis"]["rows"]
        figs["pareto"] = _rel(figures.pareto_chart(rows, alpha, fig_dir / "screening-pareto.png"), study_dir)

    ascent = stages.get("steepest_ascent")
    if ascent:
        figs["ascent"] = _rel(figures.ascent_chart([r["step"] for r in ascent["runs"]], [r["angle_deg"] for r in ascent["runs"]],
                                                   ascent["target_deg"], ascent["best_step"], fig_dir / "steepest-ascent.png"), study_dir)

    surfaces: list[dict[str, str]] = []
    diagnostics: dict[str, str] = {}
    contours: list[dict[str, str]] = []
    box = stages.get("box_behnken")
    optimum = stages.get("optimum")
    if box:
        analysis = box["analysis"]
        labels = analysis["factors"]
        bounds = {lab: tuple(v) for lab, v in analysis["bounds"].items()}
        code_to_name = {v["code"]: k for k, v in box["factors"].items()}
        held = {lab: 0.0 for lab in labels}  # the other factors at their centre (Design-Expert's default)
        for a, b in box.get("interacting_pairs", []):
            # only the runs that lie on this slice (the other factors at coded 0)
            points = [{**{box["factors"][n]["code"]: v for n, v in r["params"].items() if n in box["factors"]},
                       "angle_deg": r["angle_deg"]} for r in box["runs"] if r["angle_deg"] is not None
                      and all(abs(c) < 1e-9 for lab, c in r["coded"].items() if lab not in (a, b))]
            path = figures.surface_plot(analysis["coefficients"], (a, b), bounds, labels, held, points,
                                        fig_dir / f"surface-{a}-{b}.png",
                                        names={lab: f"({code_to_name.get(lab, '')})" for lab in labels})
            surfaces.append({"pair": f"{a} x {b}", "png": _rel(path, study_dir),
                             "names": f"{code_to_name.get(a, a)} x {code_to_name.get(b, b)}"})
        diagnostics, contours = _fit_diagnostics(box, optimum, meta, study_dir, fig_dir)

    gp_maps = _surrogate_figures(stages, study_dir, fig_dir, figs)

    verification = stages.get("verification")
    if verification:
        test = verification["test"]
        figs["verification"] = _rel(figures.verification_chart(verification["values_deg"], verification["target_deg"],
                                                                test.get("mean", sum(verification["values_deg"]) / len(verification["values_deg"])),
                                                                fig_dir / "verification.png"), study_dir)
        tost = verification.get("equivalence")
        if tost and tost.get("ci95") and tost.get("ci_tost"):
            figs["verification_ci"] = _rel(figures.verification_ci_chart(
                verification["values_deg"], verification["target_deg"], verification["margin_deg"], tost["mean"],
                tost["ci95"], tost["ci_tost"], fig_dir / "verification-ci.png"), study_dir)

    pictures = _pictures(stages, study_dir)
    particle = config.get("study", {}).get("particle_material", "tea")
    raw = meta.get("materials", {})
    # the particle material is atom type 1 / the first row everywhere
    materials = {name: raw[name] for name in sorted(raw, key=lambda n: (n != particle, n))}
    calibrated = meta.get("calibrated")
    exports: dict[str, str] = {}
    liggghts = ""
    if calibrated:
        significant = meta.get("calibrated_factors") or (screening.get("significant", []) if screening else [])
        params = ParameterSet.from_study(materials, calibrated, significant,
                                         notes=(f"study {config.get('study', {}).get('name', '')}: calibrated against the "
                                                f"physical repose angle {meta.get('target', {}).get('angle_deg')} deg",)
                                         + (("revised after its verification failed: NOT verified",)
                                            if (meta.get("uncertainty") or {}).get("revised") else ()))
        exports = {k: _rel(v, study_dir) for k, v in write_exports(params, study_dir).items()}
        liggghts = to_liggghts(params)

    wall = [r.wall_time_s for r in runs if r.wall_time_s]
    from demcal.dem.materials import PAPER_CODES
    from demcal.study.stages import STAGES

    codes = {f["name"]: f.get("code") or PAPER_CODES.get(f["name"], f"X{i + 1}")
             for i, f in enumerate(config.get("factors", []))}
    order = list(meta.get("stages") or STAGES)  # the strategy's stages, in order
    names = list(dict.fromkeys([*STAGES, "initial", "surrogate", *order]))
    stages = {name: stages.get(name) for name in names}  # a stage not reached yet is None
    context = {
        "config": config, "meta": meta, "stages": stages, "figs": figs, "surfaces": surfaces, "pictures": pictures,
        "diagnostics": diagnostics, "contours": contours,
        "material_sources": _material_sources(config, materials),
        "materials": materials, "calibrated": calibrated, "exports": exports, "liggghts": liggghts,
        "counts": counts, "n_runs": len(runs), "gp_maps": gp_maps,
        "calibrated_factors": meta.get("calibrated_factors") or (screening or {}).get("significant", []),
        "strategy": meta.get("strategy", "paper"), "uncertainty": meta.get("uncertainty") or {}, "n_finished": sum(r.status == "finished" for r in runs),
        "run_time_s": sum(wall), "alpha": alpha, "titles": PARAMETER_TITLES, "codes": codes,
        "generated": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
        "decisions": [(name, d) for name in order if stages.get(name) for d in stages[name].get("decisions", [])],
        "hosts": sorted({(r.host or "").split(":")[0] for r in runs if r.host}),
        "engines": sorted({r.engine_version for r in runs if r.engine_version}),
    }
    html = _env().get_template("report.html.j2").render(**context)
    out = study_dir / "report.html"
    out.write_text(html)
    return out


def _fit_diagnostics(box: dict[str, Any], optimum: dict[str, Any] | None, meta: dict[str, Any], study_dir: Path,
                     fig_dir: Path) -> tuple[dict[str, str], list[dict[str, str]]]:
    """Design-Expert's diagnostics of the quadratic fit: residual plots from the Box-Behnken runs and
    the fitted coefficients, and a contour plot per factor pair through the optimum with the target."""
    import itertools

    analysis = box["analysis"]
    labels = analysis["factors"]
    coefficients = analysis["coefficients"]
    done = [r for r in box["runs"] if r.get("angle_deg") is not None]
    diagnostics: dict[str, str] = {}
    if len(done) >= 3:
        predicted = [float(figures.evaluate_polynomial(coefficients, {lab: np.asarray(r["coded"][lab]) for lab in labels}))
                     for r in done]
        paths = figures.diagnostics_charts([r["angle_deg"] for r in done], predicted, [r["point"] for r in done], fig_dir)
        diagnostics = {k: _rel(v, study_dir) for k, v in paths.items()}
    bounds = {lab: tuple(v) for lab, v in analysis["bounds"].items()}
    code_to_name = {v["code"]: k for k, v in box["factors"].items()}
    target = (optimum or {}).get("target_deg", meta.get("target", {}).get("angle_deg"))
    at = dict((optimum or {}).get("coded") or {})
    held = {lab: float(at.get(lab, 0.0)) for lab in labels}  # the slice through the optimum
    contours = []
    for a, b in itertools.combinations(labels, 2):
        path = figures.contour_plot(coefficients, (a, b), bounds, labels, held, float(target),
                                    held if optimum else None, fig_dir / f"contour-{a}-{b}.png",
                                    names={lab: f"({code_to_name.get(lab, '')})" for lab in labels})
        contours.append({"pair": f"{a} x {b}", "png": _rel(path, study_dir),
                         "names": f"{code_to_name.get(a, a)} x {code_to_name.get(b, b)}",
                         "held": "the other factors at the optimum" if optimum and len(labels) > 2 else
                                 ("the other factors at their centre" if len(labels) > 2 else "")})
    return diagnostics, contours


# the seed paper's Table 2 (intrinsic parameters of tea leaves and PVC)
PAPER_TABLE2 = {"tea": {"density_kg_m3": 851.4, "shear_modulus_pa": 3.3e6, "poisson_ratio": 0.4},
                "pvc": {"density_kg_m3": 1200.0, "shear_modulus_pa": 1.8e10, "poisson_ratio": 0.45}}


def _material_sources(config: dict[str, Any], materials: dict[str, dict[str, float]]) -> dict[str, str]:
    """Where each material's intrinsic parameters came from, and whether they are the paper's Table 2."""
    given = config.get("materials") or {}
    rig = config.get("rig")
    rig_text = f"the rig config {rig!r}" if isinstance(rig, str) else "the rig config"
    out = {}
    for name, values in materials.items():
        entry = given.get(name) or {}
        if entry.get("lab_result"):
            source = f"lab result {entry['lab_result']} (demcal lab properties --json)"
        elif name in given:
            source = f"the study config's [materials.{name}]"
        else:
            source = f"{rig_text}, [materials.{name}]"
        paper = PAPER_TABLE2.get(name.split("@")[0])
        if paper and all(abs(values.get(k, float("nan")) - v) <= 1e-9 * abs(v) for k, v in paper.items()):
            source += "; = Table 2 of the seed paper"
        elif paper:
            differ = [k for k, v in paper.items() if not abs(values.get(k, float("nan")) - v) <= 1e-9 * abs(v)]
            source += f"; differs from the paper's Table 2 in {', '.join(differ)}"
        out[name] = source
    return out


def _surrogate_figures(stages: dict[str, Any], study_dir: Path, fig_dir: Path, figs: dict[str, str]) -> list[dict]:
    """The surrogate's run sequence and its GP maps (mean with the target contour, sd) per pair."""
    surrogate = stages.get("surrogate")
    if not surrogate:
        return []
    first = stages.get("screening") or stages.get("initial") or {}
    initial = [a for row in first.get("runs", []) for a in row.get("angles_deg", [])]
    result = surrogate.get("result") or {}
    margin = result.get("margin_deg")
    if not margin:
        placement = next((d for d in surrogate.get("decisions", []) if d["what"] == "placement margin"), None)
        margin = float(placement["value"]) if placement else 0.0
    figs["sequence"] = _rel(figures.sequence_chart(initial, surrogate.get("sequence", []), surrogate.get("iterations", []),
                                                   surrogate["target_deg"], margin, fig_dir / "surrogate-sequence.png"),
                            study_dir)
    maps = []
    calibrated = result.get("params") or {}
    for grid in result.get("grids", []):
        pair = grid["pair"]
        others = [n for n in result.get("active", []) if n not in pair]
        on_slice = [row["params"] for row in surrogate.get("sequence", [])
                    if all(abs(row["params"].get(n, 0.0) - calibrated.get(n, 0.0)) < 1e-9 for n in others)]
        path = figures.gp_map(grid, surrogate["target_deg"], calibrated, on_slice,
                              fig_dir / f"gp-{'-'.join(pair)}.png", names=PARAMETER_TITLES)
        maps.append({"pair": " x ".join(pair), "png": _rel(path, study_dir)})
    return maps


def _rel(path: Path, root: Path) -> str:
    return Path(path).resolve().relative_to(root.resolve()).as_posix()


def _pictures(stages: dict[str, Any], study_dir: Path) -> list[dict[str, str]]:
    """Pile pictures the runner wrote (PNG files listed in its result), verification runs first."""
    out: list[dict[str, str]] = []
    for stage in ("verification", "steepest_ascent", "box_behnken", "screening"):
        for row in (stages.get(stage) or {}).get("runs", []):
            for picture in row.get("pictures", []):
                if (study_dir / picture).is_file() and len(out) < 12:
                    out.append({"png": Path(picture).as_posix(), "caption": f"{stage} point {row['point']}: "
                                f"{_fmt(row['angle_deg'])} deg"})
    return out


def _restore_factor_order(stages: dict[str, Any], meta: dict[str, Any], order: list[str]) -> None:
    """The store keeps JSON with sorted keys; tables follow the config's factor order."""
    rank = {name: i for i, name in enumerate(order)}

    def ordered(mapping: dict[str, Any]) -> dict[str, Any]:
        return {k: mapping[k] for k in sorted(mapping, key=lambda k: (rank.get(k, len(rank)), k))}

    for stage, key in (("screening", "factors"), ("box_behnken", "factors"), ("optimum", "actual"),
                       ("steepest_ascent", "fixed")):
        if stage in stages and isinstance(stages[stage].get(key), dict):
            stages[stage][key] = ordered(stages[stage][key])
    if isinstance(meta.get("calibrated"), dict):
        meta["calibrated"] = ordered(meta["calibrated"])
