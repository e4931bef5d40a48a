"""The Rig contract: what every virtual test bench of demcal fills in.

A rig is a config model plus ``run(config, params, seed, out_dir) -> RigResult``:

- ``config_model``: the pydantic model of the rig's TOML (its presets ship as package data);
- ``load_config(reference, overrides)``: a TOML path, a preset name, a dict (TOML shape) or
  None (the model's defaults), with overrides (``{particle}_{wall}_{property}`` contact
  parameters or dotted paths) -> a validated config, or one DemcalError naming the field;
- ``with_study(data, materials, particle, wall, templates)``: the study's materials and
  templates merged into the rig's TOML dict (the only way a study reaches a rig's settings);
- ``run(...)``: one virtual test at one parameter set and seed -> :class:`RigResult`, the
  responses it measured by name with their units, counts, timings, pictures and files.

Rigs are registered by name under the entry-point group ``demcal.rigs`` (``pyproject.toml``),
so a user package adds one without touching demcal (see :mod:`demcal.rigs.registry`).
"""

from __future__ import annotations

import copy
import math
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping

from pydantic import BaseModel

from demcal.errors import DemcalError


@dataclass(frozen=True)
class Response:
    """One measured quantity of a run: its value (NaN when it could not be measured), unit and meaning."""

    value: float
    unit: str
    description: str = ""

    def to_dict(self) -> dict[str, Any]:
        return {"value": _finite_or_none(self.value), "unit": self.unit, "description": self.description}


@dataclass(frozen=True, eq=False)
class RigResult:
    """What one run of a rig hands back: named responses with units, and how the run went."""

    rig: str
    responses: dict[str, Response]
    parameters: dict[str, float]  # the contact parameters the run used, by their study names
    seed: int
    counts: dict[str, int] = field(default_factory=dict)  # spheres, bodies, steps, ...
    timings: dict[str, float] = field(default_factory=dict)  # wall_time_s, simulated_time_s, ...
    pictures: tuple[str, ...] = ()  # picture files (names in out_dir)
    files: dict[str, str] = field(default_factory=dict)
    record: dict[str, Any] = field(default_factory=dict)  # the rig's own full record (JSON-able)
    native: Any = None  # the rig's own result object (ReposeResult, ...), not serialised

    def value(self, name: str) -> float:
        """The value of response ``name`` (DemcalError listing the responses when unknown)."""
        if name not in self.responses:
            raise DemcalError(f"rig {self.rig!r} measured no {name!r}; its responses: {', '.join(self.responses)}",
                              field="response")
        return float(self.responses[name].value)

    def to_dict(self) -> dict[str, Any]:
        """The rig's record with the contract's typed parts beside it (JSON-able)."""
        return {**self.record, "rig": self.rig,
                "responses": {name: r.to_dict() for name, r in self.responses.items()},
                "parameters": dict(self.parameters), "seed": self.seed, "counts": dict(self.counts),
                "timings": dict(self.timings), "pictures": list(self.pictures), "files": dict(self.files)}

    def study_record(self, response: str) -> dict[str, Any]:
        """The record a study stores for one run: ``response`` names the fitted response and
        ``response_value`` its value; ``angle_deg`` repeats that value (the key stored records and
        plug-in runners use, kept as an alias)."""
        value = self.value(response)
        out = self.to_dict()
        out.update({"response": response, "response_value": value, "response_unit": self.responses[response].unit,
                    "angle_deg": value})
        return out


class Rig(ABC):
    """A virtual test bench. Subclasses set the class attributes and implement the methods."""

    name: ClassVar[str]
    description: ClassVar[str]
    config_model: ClassVar[type[BaseModel]]
    # preset name -> path of its TOML inside the demcal package (e.g. "data/rigs/repose-quick.toml")
    presets: ClassVar[dict[str, str]] = {}
    # response name -> (unit, meaning); the first is the default a study fits
    responses: ClassVar[dict[str, tuple[str, str]]]
    default_response: ClassVar[str]

    # -- configs ---------------------------------------------------------------------------
    @abstractmethod
    def load_config(self, reference: str | Path | Mapping[str, Any] | None = None,
                    overrides: Mapping[str, Any] | None = None) -> BaseModel:
        """A TOML path, a preset name, a TOML-shaped dict or None (defaults) + overrides -> config."""

    def config_to_dict(self, config: BaseModel) -> dict[str, Any]:
        """The config as a TOML-shaped dict (what load_config reads back to an equal config)."""
        return config.model_dump(mode="json", exclude_none=True)

    @abstractmethod
    def parameter_names(self, config: BaseModel) -> list[str]:
        """The contact parameters this config lets a study vary, by their study names."""

    @abstractmethod
    def with_study(self, data: dict[str, Any], materials: Mapping[str, Mapping[str, float]], particle: str,
                   wall: str, templates: list[dict[str, Any]]) -> dict[str, Any]:
        """The TOML dict ``data`` with the study's materials (name -> density_kg_m3, shear_modulus_pa,
        poisson_ratio), particle and wall material names and templates (name, mass_rate, file) merged in."""

    # the sections of ``[materials]`` that hold the particle's and the wall's material (their roles)
    material_roles: ClassVar[tuple[str, str]] = ("particle", "wall")

    def with_study_materials(self, data: dict[str, Any], materials: Mapping[str, Mapping[str, float]],
                             particle: str, wall: str) -> dict[str, Any]:
        """A copy of ``data`` whose particle and wall roles carry the study's material names and, where the
        study gives them (``density_kg_m3``, ``shear_modulus_pa``, ``poisson_ratio``), their values."""
        merged = copy.deepcopy(data)
        roles = merged.setdefault("materials", {})
        for role, name in zip(self.material_roles, (particle, wall)):
            section = roles.setdefault(role, {})
            section["name"] = name
            if name in materials:
                m = materials[name]
                section.update({"density": m["density_kg_m3"], "shear_modulus": m["shear_modulus_pa"],
                                "poisson_ratio": m["poisson_ratio"]})
        return merged

    # -- running ---------------------------------------------------------------------------
    @abstractmethod
    def run(self, config: BaseModel, params: Mapping[str, float] | None = None, seed: int = 0,
            out_dir: str | Path | None = None, progress: Any = None) -> RigResult:
        """One virtual test with ``params`` (contact parameters) over the config, at ``seed``."""

    def with_params(self, config: BaseModel, params: Mapping[str, float] | None) -> BaseModel:
        """The config with the parameter set applied (through the rig's own override rules)."""
        if not params:
            return config
        return self.load_config(self.config_to_dict(config), overrides=params)

    # names a response was known by before (old study configs): alias -> response
    response_aliases: ClassVar[dict[str, str]] = {}

    def check_response(self, response: str | None, field: str = "response") -> str:
        """``response`` (or its alias) if this rig measures it (None: the default), else a DemcalError."""
        if response is None:
            return self.default_response
        response = self.response_aliases.get(response, response)
        if response not in self.responses:
            raise DemcalError(f"unknown response {response!r} of rig {self.name!r}; use one of "
                              f"{', '.join(self.responses)}", field=field)
        return response

    def response(self, name: str, value: float) -> Response:
        unit, meaning = self.responses[name]
        return Response(float("nan") if value is None else float(value), unit, meaning)


def _finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(float(x)) else float(x)
