"""The simulation context of a study: the runner's options, the full rig config (the study's
materials and templates merged in, validated by the rig's own loader) and the materials."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from demcal.errors import DemcalError
from demcal.study.config import DEFAULT_RUNNER, StudyConfig


def simulation_context(cfg: StudyConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """(runner options actually passed, the context whose hash is part of every run id)."""
    options = dict(cfg.runner_options)
    if cfg.runner == DEFAULT_RUNNER:
        options = {**options, "rig": effective_rig(cfg)}
    context = {"runner": cfg.runner, "runner_options": options}
    return options, context


def effective_rig(cfg: StudyConfig) -> dict[str, Any]:
    """The repose config as a full dict: the rig's file or inline table + the study's
    materials and templates; validated by the rig's own loader (errors name `rig.*`)."""
    from demcal.rigs import repose_config as rc

    def load(reference: str) -> dict[str, Any]:
        path = cfg.resolve_path(reference)
        return rc.load_repose_config(path if path.exists() else reference).to_toml_dict()

    try:
        if isinstance(cfg.rig, str):
            base = load(cfg.rig)
        else:
            inline = dict(cfg.rig or {})
            reference = inline.pop("base", None)
            # an inline table on top of a preset or file: `[rig] base = "repose-quick"` + changed keys
            base = rc.repose_config_from_dict(rc.deep_merge(copy.deepcopy(load(reference)), inline) if reference else inline).to_toml_dict()
        merged = _merge_study_into_rig(base, cfg)
        return rc.repose_config_from_dict(merged).to_toml_dict()
    except DemcalError as exc:
        raise DemcalError(str(exc).removeprefix(f"{exc.field}: ") if exc.field else str(exc),
                          field=f"rig.{exc.field}" if exc.field else "rig") from None
    except OSError as exc:
        raise DemcalError(f"cannot read the rig config ({exc}); give an existing repose TOML, a preset name "
                          "or an inline [rig] table", field="rig") from None


def rig_materials(rig: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Intrinsic parameters as the rig config holds them (when the study gives none)."""
    return {name: {"density_kg_m3": float(m["density"]), "shear_modulus_pa": float(m["shear_modulus"]),
                   "poisson_ratio": float(m["poisson_ratio"])} for name, m in rig.get("materials", {}).items()}


def _merge_study_into_rig(base: dict[str, Any], cfg: StudyConfig) -> dict[str, Any]:
    merged = json.loads(json.dumps(base))
    for name, material in resolved_materials(cfg).items():
        if name in merged.get("materials", {}):
            merged["materials"][name].update({"density": material["density_kg_m3"],
                                              "shear_modulus": material["shear_modulus_pa"],
                                              "poisson_ratio": material["poisson_ratio"]})
    if cfg.templates:
        merged.setdefault("particles", {})["kind"] = "templates"
        merged["particles"]["templates"] = [
            {"name": t.name, "mass_rate": t.mass_rate_kg_s, **({"file": str(cfg.resolve_path(t.file))} if t.file else {})}
            for t in cfg.templates]
    return merged


def resolved_materials(cfg: StudyConfig) -> dict[str, dict[str, float]]:
    """Intrinsic parameters per material, from the config or its `demcal lab` result file."""
    out: dict[str, dict[str, float]] = {}
    for name, material in cfg.materials.items():
        values = {"density_kg_m3": material.density_kg_m3, "shear_modulus_pa": material.shear_modulus_pa,
                  "poisson_ratio": material.poisson_ratio}
        if material.lab_result is not None:
            values.update({k: v for k, v in read_lab_result(cfg.resolve_path(material.lab_result),
                                                              field=f"materials.{name}.lab_result").items()
                           if values.get(k) is None})
        out[name] = {k: float(v) for k, v in values.items()}
    return out


_LAB_KEYS = {
    "density_kg_m3": ("density_kg_m3", "density", "true_density_kg_m3"),
    "shear_modulus_pa": ("shear_modulus_pa", "shear_modulus"),
    "poisson_ratio": ("poisson_ratio", "poissons_ratio"),
}


def read_lab_result(path: Path, field: str) -> dict[str, float]:
    """Read the JSON `demcal lab --json` writes (values or {mean, sd, n} objects; any nesting)."""
    try:
        data = json.loads(path.read_text())
    except json.JSONDecodeError as exc:
        raise DemcalError(f"{path} is not JSON ({exc}); give the file `demcal lab --json` wrote", field=field) from None
    flat: dict[str, Any] = {}

    def walk(node: Any, key: str = "") -> None:
        if isinstance(node, dict):
            if "mean" in node and key:
                flat[key] = node["mean"]
            for k, v in node.items():
                walk(v, k)
        elif isinstance(node, (int, float)) and key:
            flat.setdefault(key, node)

    walk(data)
    out: dict[str, float] = {}
    for target, names in _LAB_KEYS.items():
        for name in names:
            if name in flat:
                out[target] = float(flat[name])
                break
        else:
            raise DemcalError(f"{path} has no {target} (looked for {', '.join(names)}); run `demcal lab` on the "
                              "readings or give the value in the config", field=field)
    return out
