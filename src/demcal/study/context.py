"""The simulation context of a study: the runner's options, the rig (from demcal.rigs.registry) and
its full config (the study's materials and templates merged in through the rig's contract,
validated by the rig's own loader) and the materials."""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from demcal.errors import DemcalError
from demcal.rigs.config_io import deep_merge
from demcal.rigs.contract import Rig
from demcal.study.config import DEFAULT_RUNNER, StudyConfig, check_runner_options


def simulation_context(cfg: StudyConfig) -> tuple[dict[str, Any], dict[str, Any]]:
    """(runner options actually passed, the context whose hash is part of every run id)."""
    options = dict(cfg.runner_options)
    if cfg.runner == DEFAULT_RUNNER:
        rig, data = effective_rig_of(cfg)
        options = {**options, "rig": data}
        if rig.name != "repose":  # the repose test is the runner's default: its studies keep their run ids
            options["rig_name"] = rig.name
        if cfg.response is not None:
            options["response"] = cfg.response
    check_runner_options(cfg.runner, options)  # before any run: a misspelt option would fail every one
    context = {"runner": cfg.runner, "runner_options": options}
    return options, context


def study_rig(cfg: StudyConfig) -> tuple[Rig, Any]:
    """The study's rig (the registry's) and the config reference it reads: ``rig = "NAME"`` (a
    registered rig, its defaults), ``rig = "PRESET"`` / ``"file.toml"``, or a ``[rig]`` table
    (``kind = "NAME"``, ``base = "PRESET or file"`` and keys over it)."""
    from demcal.rigs import registry

    if isinstance(cfg.rig, str):
        path = cfg.resolve_path(cfg.rig)
        rig, reference = registry.resolve(cfg.rig)
        return rig, (path if reference is not None and path.exists() else reference)
    inline = dict(cfg.rig or {})
    kind, base = inline.pop("kind", None), inline.pop("base", None)
    if base is not None and cfg.resolve_path(base).exists():
        base = cfg.resolve_path(base)
    if kind is not None:
        rig = registry.get_rig(str(kind))
    elif base is not None:
        rig = registry.resolve(str(base))[0] if not isinstance(base, Path) else registry.get_rig("repose")
    else:
        rig = registry.get_rig("repose")
    return rig, {"base": base, "inline": inline}


def effective_rig_of(cfg: StudyConfig) -> tuple[Rig, dict[str, Any]]:
    """The rig and its config as a full dict: the rig's file, preset or inline table + the study's
    materials and templates (through the rig's ``with_study``); validated by the rig's own loader
    (errors name ``rig.*``)."""
    rig = None
    try:
        rig, reference = study_rig(cfg)
        if isinstance(reference, dict):
            base, inline = reference["base"], reference["inline"]
            # an inline table on top of a preset or file: `[rig] base = "repose-quick"` + changed keys
            start = rig.config_to_dict(rig.load_config(base)) if base is not None else {}
            data = rig.config_to_dict(rig.load_config(deep_merge(copy.deepcopy(start), inline)))
        else:
            data = rig.config_to_dict(rig.load_config(reference))
        templates = [{"name": t.name, "mass_rate": t.mass_rate_kg_s,
                      **({"file": str(cfg.resolve_path(t.file))} if t.file else {})} for t in cfg.templates]
        merged = rig.with_study(data, resolved_materials(cfg), cfg.study.particle_material, cfg.study.wall_material,
                                templates)
        return rig, rig.config_to_dict(rig.load_config(merged))
    except DemcalError as exc:
        if exc.field == "rig" and rig is None:
            raise
        raise DemcalError(str(exc).removeprefix(f"{exc.field}: ") if exc.field else str(exc),
                          field=f"rig.{exc.field}" if exc.field else "rig") from None
    except OSError as exc:
        raise DemcalError(f"cannot read the rig config ({exc}); give an existing rig TOML, a preset name "
                          "or an inline [rig] table", field="rig") from None


def effective_rig(cfg: StudyConfig) -> dict[str, Any]:
    """The study's rig config as a full dict (see effective_rig_of)."""
    return effective_rig_of(cfg)[1]


def rig_materials(rig: dict[str, Any]) -> dict[str, dict[str, float]]:
    """Intrinsic parameters as the rig config holds them (when the study gives none)."""
    return {m["name"]: {"density_kg_m3": float(m["density"]), "shear_modulus_pa": float(m["shear_modulus"]),
                        "poisson_ratio": float(m["poisson_ratio"])} for m in rig.get("materials", {}).values()}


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
        out[name] = _validated(name, {k: float(v) for k, v in values.items()})
    return out


def _validated(name: str, values: dict[str, float]) -> dict[str, float]:
    """The values checked by the one material model (config_io.MaterialConfig: bounds and their reasons)."""
    from pydantic import ValidationError

    from demcal.rigs.config_io import MaterialConfig, validation_error

    try:
        MaterialConfig(name=name, density=values["density_kg_m3"], shear_modulus=values["shear_modulus_pa"],
                       poisson_ratio=values["poisson_ratio"])
    except ValidationError as exc:
        err = validation_error(exc, MaterialConfig)
        raise DemcalError(str(err).removeprefix(f"{err.field}: "), field=f"materials.{name}.{err.field}") from None
    return values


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
