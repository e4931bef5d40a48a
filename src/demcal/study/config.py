"""The study config: one TOML file that says everything a calibration needs.

Validated by pydantic v2 before any simulation starts; every problem is raised as a
DemcalError naming the dotted field and the fix (the CLI prints it as one line, exit 2).
"""

from __future__ import annotations

import hashlib
import importlib
import inspect
import json
import math
import re
import tomllib
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, Strict, ValidationError, field_validator, model_validator

from demcal.dem.materials import CONTACT_PROPERTIES, PAPER_CODES, pair_parameter_names  # noqa: F401 -- re-exported
from demcal.errors import DemcalError, did_you_mean, read_text
from demcal.rigs.config_io import MATERIAL_NAME_PATTERN, fields_at

# The runner of the registered rigs (demcal.rigs.registry), under the name stored studies hash.
DEFAULT_RUNNER = "demcal.study.runners:repose_runner"


class _Strict(BaseModel):
    # finite: `density_kg_m3 = inf` passes gt=0 otherwise (and ran a whole study before the exports failed);
    # strict: TOML has types, so `seed = true` is not seed 1 and `angle_deg = "32.6"` (text) is not a number
    # (a float field still takes an integer: `high = 1`)
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False, strict=True)


# A (low, high) pair: TOML (and the stored JSON config) gives an array, which strict mode would refuse as a tuple.
_Pair = Annotated[tuple[float, float], Strict(False)]


# Material names reach the engine, pictures and exports (LIGGGHTS scripts, TOML keys): the exports' rule.
_MATERIAL_RULE = "a letter, then letters, digits, '_' or '-' (the name reaches the exports: LIGGGHTS scripts, TOML)"


class StudySection(_Strict):
    # the name makes the default folder (study-NAME) and the report's title: one path component
    name: str = Field(default="study", max_length=100)
    description: str = ""
    seed: int = Field(default=0, ge=0)
    replicates_per_point: int = Field(default=1, ge=1, le=100)
    particle_material: str = Field(default="tea", pattern=MATERIAL_NAME_PATTERN, max_length=64)
    wall_material: str = Field(default="pvc", pattern=MATERIAL_NAME_PATTERN, max_length=64)

    @field_validator("name")
    @classmethod
    def _one_path_component(cls, value: str) -> str:
        if any(c in value for c in "/\\\x00") or value.strip(" .") == "":
            raise ValueError(f"{value!r} cannot name a folder (study-NAME); use letters, digits, '_', '-' or spaces, "
                             "no '/' or '\\'")
        return value


class MaterialEntry(_Strict):
    """How a study gives one material: values (SI, unit in the key) or a `demcal lab` result file.
    It resolves (study.context.resolved_materials) to the one material model of the rigs,
    demcal.rigs.config_io.MaterialConfig, and is validated by it."""

    density_kg_m3: float | None = Field(default=None, gt=0, le=22590.0)  # osmium, the densest element: 22 590
    shear_modulus_pa: float | None = Field(default=None, gt=0, le=1e12)  # diamond: ~0.5e12 Pa
    poisson_ratio: float | None = Field(default=None, gt=-1.0, lt=0.5)
    lab_result: str | None = None


class TemplateConfig(_Strict):
    name: str
    mass_rate_kg_s: float = Field(gt=0)
    file: str | None = None  # a saved template (.npz, or EDEM .csv) instead of a built-in shape


class TargetConfig(_Strict):
    angle_deg: float | None = Field(default=None, gt=0, lt=90)
    replicates_deg: list[float] = Field(default_factory=list)

    @model_validator(mode="after")
    def _need_angle(self) -> "TargetConfig":
        if self.angle_deg is None and len(self.replicates_deg) == 0:
            raise ValueError("give angle_deg (the physical repose angle, e.g. 32.62) or replicates_deg")
        for value in self.replicates_deg:
            if not 0 < value < 90:
                raise ValueError(f"replicates_deg holds {value}; every angle must lie in (0, 90) degrees")
        # the verification's Welch t-test needs two physical replicates (one ran the whole study, then failed)
        if len(self.replicates_deg) == 1:
            raise ValueError(f"replicates_deg holds one angle ({self.replicates_deg[0]}); the t-test against the "
                             "physical replicates needs at least 2: give them all, or angle_deg alone")
        # angle_deg is the study's target, the replicates are what the t-test compares with: they must agree
        if self.angle_deg is not None and self.replicates_deg:
            low, high = min(self.replicates_deg), max(self.replicates_deg)
            if not low <= self.angle_deg <= high:
                mean = sum(self.replicates_deg) / len(self.replicates_deg)
                raise ValueError(f"angle_deg = {self.angle_deg} lies outside its replicates_deg ({low}..{high}, mean "
                                 f"{mean:.4g}): the study aims at angle_deg but the t-test compares with the "
                                 "replicates; give their mean as angle_deg, or drop one of the two")
        return self

    @property
    def value_deg(self) -> float:
        if self.angle_deg is not None:
            return float(self.angle_deg)
        return float(sum(self.replicates_deg) / len(self.replicates_deg))


class FactorConfig(_Strict):
    name: str
    low: float
    high: float
    code: str | None = None

    @model_validator(mode="after")
    def _order(self) -> "FactorConfig":
        if not (math.isfinite(self.low) and math.isfinite(self.high)):
            raise ValueError("low and high must be finite numbers")
        if self.low >= self.high:
            raise ValueError(f"range low {self.low} >= high {self.high}; set low < high")
        return self

    @property
    def middle(self) -> float:
        return 0.5 * (self.low + self.high)


class ScreeningConfig(_Strict):
    design: Literal["plackett_burman"] = "plackett_burman"
    runs: int = Field(default=12, ge=4)
    selection: Literal["alpha", "top_k"] = "alpha"
    alpha: float = Field(default=0.05, gt=0, lt=1)
    top_k: int = Field(default=3, ge=2)  # a response-surface design needs >= 2 factors
    max_significant: int | None = Field(default=None, ge=2)
    min_significant: int = Field(default=2, ge=2)  # 2: a face-centred CCD; 3: the paper's Box-Behnken
    fallback_top_k: int = Field(default=3, ge=2)
    significant: list[str] | None = None  # override: take these factors, skip the selection rule


class SteepestAscentConfig(_Strict):
    steps: int = Field(default=5, ge=3)
    step_sizes: dict[str, float] = Field(default_factory=dict)  # factor -> step (actual units, > 0)
    start: dict[str, float] = Field(default_factory=dict)  # factor -> value of step 1
    path: dict[str, list[float]] = Field(default_factory=dict)  # factor -> its value at every step
    extend_at_end: bool = True
    max_extra_steps: int = Field(default=2, ge=0)
    chosen_step: int | None = Field(default=None, ge=1)  # override the least-error pick

    @field_validator("step_sizes")
    @classmethod
    def _positive_steps(cls, value: dict[str, float]) -> dict[str, float]:
        for name, step in value.items():
            if not step > 0:
                raise ValueError(f"step for {name} is {step}; steps are magnitudes, give a value > 0 (the sign comes from the effect)")
        return value

    @model_validator(mode="after")
    def _path_lengths(self) -> "SteepestAscentConfig":
        for name, values in self.path.items():
            if len(values) != self.steps:
                raise ValueError(f"path for {name} has {len(values)} values; give one per step ({self.steps})")
        # the override picks among the steps run (a step beyond them was found only after the whole ascent ran)
        if self.chosen_step is not None and self.chosen_step > self.steps:
            raise ValueError(f"chosen_step = {self.chosen_step} is beyond the path's {self.steps} steps; choose one "
                             f"of 1..{self.steps} or raise steps")
        return self


class BoxBehnkenConfig(_Strict):
    center_points: int = Field(default=5, ge=1)
    levels: dict[str, _Pair] = Field(default_factory=dict)  # override: factor -> (low, high)

    @field_validator("levels")
    @classmethod
    def _ordered(cls, value: dict[str, tuple[float, float]]) -> dict[str, tuple[float, float]]:
        for name, (low, high) in value.items():
            if not low < high:
                raise ValueError(f"levels for {name} are ({low}, {high}); set low < high")
        return value


class OptimumConfig(_Strict):
    target_deg: float | None = Field(default=None, gt=0, lt=90)  # default: the physical target


class VerificationConfig(_Strict):
    """Runs at the calibrated set with seeds the study never used, and the test that decides.

    `test`: "equivalence" (TOST: is the mean within target +- margin_deg, with confidence?) or
    "t-test" (the paper's: is a difference detectable?); default: the strategy's (paper: t-test,
    surrogate: equivalence). Both are computed and reported. Equivalence is sequential: it starts
    with `runs` and adds runs up to `max_runs` while the CI is too wide to decide, at most `looks`
    looks, each at the nominal level that spends `alpha` over them (Pocock; demcal.doe.sequential).
    """

    runs: int = Field(default=5, ge=2, le=1000)
    max_runs: int | None = Field(default=None, ge=2, le=1000)  # default: runs (t-test), 30 (equivalence)
    alpha: float = Field(default=0.05, gt=0, lt=0.5)
    looks: int = Field(default=4, ge=1, le=8)  # equivalence: looks at most (runs, 2 runs, 4 runs, ..., max_runs)
    test: Literal["equivalence", "t-test"] | None = None
    margin_deg: float | None = Field(default=None, gt=0, le=20)  # default: from target.replicates_deg, else 1.0

    @model_validator(mode="after")
    def _max_at_least_runs(self) -> "VerificationConfig":
        if self.max_runs is not None and self.max_runs < self.runs:
            raise ValueError(f"max_runs = {self.max_runs} is below runs = {self.runs}; raise max_runs or lower runs")
        if self.margin_deg is not None and not math.isfinite(self.margin_deg):
            raise ValueError("margin_deg must be a finite number of degrees")
        return self


class ExecutionConfig(_Strict):
    max_retries: int = Field(default=2, ge=0)  # re-runs of a run whose worker was lost
    on_failure: Literal["stop", "continue"] = "stop"
    workers: int | None = Field(default=None, ge=1)


class StudyConfig(_Strict):
    study: StudySection = Field(default_factory=StudySection)
    materials: dict[str, MaterialEntry] = Field(default_factory=dict)
    templates: list[TemplateConfig] = Field(default_factory=list)
    # the virtual test: a registered rig's name ("inclined-plane"), a preset ("repose-quick"), a TOML
    # path, or a [rig] table (kind = rig name, base = preset or file, and keys of the rig's config)
    rig: str | dict[str, Any] | None = None
    # the rig's response the study fits (default: the rig's own, e.g. angle_xy_deg, sliding_angle_deg)
    response: str | None = None
    target: TargetConfig
    factors: list[FactorConfig]
    screening: ScreeningConfig = Field(default_factory=ScreeningConfig)
    steepest_ascent: SteepestAscentConfig = Field(default_factory=SteepestAscentConfig)
    box_behnken: BoxBehnkenConfig = Field(default_factory=BoxBehnkenConfig)
    optimum: OptimumConfig = Field(default_factory=OptimumConfig)
    verification: VerificationConfig = Field(default_factory=VerificationConfig)
    execution: ExecutionConfig = Field(default_factory=ExecutionConfig)
    runner: str = DEFAULT_RUNNER
    runner_options: dict[str, Any] = Field(default_factory=dict)
    # [strategy] name = "paper" | "surrogate" | any module of demcal.study.strategies, plus that
    # strategy's own options (validated by its pydantic model; errors name strategy.KEY)
    strategy: dict[str, Any] = Field(default_factory=lambda: {"name": "paper"})

    # set by load_study_config: where relative paths are resolved from (not part of the TOML)
    base_dir: str = Field(default=".", exclude=True)
    _strategy_options: Any = PrivateAttr(default=None)

    @property
    def strategy_name(self) -> str:
        return str(self.strategy.get("name", "paper"))

    @property
    def strategy_options(self) -> Any:
        """The validated options model of the chosen strategy (set by parse_study_config)."""
        if self._strategy_options is None:
            from demcal.study.strategies import parse_strategy_options

            self._strategy_options = parse_strategy_options(self)
        return self._strategy_options

    @property
    def verification_test(self) -> str:
        """The test that decides `verified`: the config's, else the strategy's default."""
        if self.verification.test is not None:
            return self.verification.test
        from demcal.study.strategies import strategy_class

        return strategy_class(self.strategy_name).default_test

    @property
    def verification_max_runs(self) -> int:
        v = self.verification
        if v.max_runs is not None:
            return v.max_runs
        return v.runs if self.verification_test == "t-test" else max(v.runs, 30)

    @property
    def margin_deg(self) -> float:
        """Equivalence margin: the config's; else the physical replicates' sd (a simulated mean
        within one physical repeatability of the target), at least 0.5 deg; else 1.0 deg."""
        if self.verification.margin_deg is not None:
            return float(self.verification.margin_deg)
        replicates = self.target.replicates_deg
        if len(replicates) >= 2:
            mean = sum(replicates) / len(replicates)
            sd = math.sqrt(sum((x - mean) ** 2 for x in replicates) / (len(replicates) - 1))
            return max(0.5, float(f"{sd:.3g}"))
        return 1.0

    def margin_source(self) -> str:
        if self.verification.margin_deg is not None:
            return "set in the config (verification.margin_deg)"
        if len(self.target.replicates_deg) >= 2:
            return (f"the sd of the {len(self.target.replicates_deg)} physical replicates (target.replicates_deg), "
                    "at least 0.5 deg: a simulated mean within one physical repeatability of the target")
        return "the default 1.0 deg (no verification.margin_deg and no target.replicates_deg to derive it from)"

    @field_validator("materials")
    @classmethod
    def _material_names(cls, value: dict[str, MaterialEntry]) -> dict[str, MaterialEntry]:
        for name in value:
            if not re.fullmatch(MATERIAL_NAME_PATTERN, name) or len(name) > 64:
                raise ValueError(f"{name!r} is not a valid material name; use {_MATERIAL_RULE}")
        return value

    @property
    def factor_names(self) -> list[str]:
        return [factor.name for factor in self.factors]

    def factor(self, name: str) -> FactorConfig:
        for factor in self.factors:
            if factor.name == name:
                return factor
        raise KeyError(name)

    @property
    def target_deg(self) -> float:
        return self.optimum.target_deg if self.optimum.target_deg is not None else self.target.value_deg

    def middle_levels(self) -> dict[str, float]:
        # 12 significant digits: 0.5 * (0.01 + 0.09) is 0.05, not 0.049999999999999996
        return {factor.name: float(f"{factor.middle:.12g}") for factor in self.factors}

    def factor_code(self, name: str) -> str:
        factor = self.factor(name)
        if factor.code:
            return factor.code
        return PAPER_CODES.get(name, f"X{self.factor_names.index(name) + 1}")

    def resolve_path(self, path: str) -> Path:
        candidate = Path(path).expanduser()
        return candidate if candidate.is_absolute() else Path(self.base_dir) / candidate

    def to_toml_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)


# --- friendly errors -----------------------------------------------------------------


def _dotted(loc: tuple[Any, ...], data: Any) -> str:
    """Dotted field name; list indices become the item's name when it has one (factors.X)."""
    parts: list[str] = []
    node = data
    for item in loc:
        if isinstance(item, int):
            label = f"[{item}]"
            if isinstance(node, list) and 0 <= item < len(node) and isinstance(node[item], dict) and "name" in node[item]:
                label = f"[{node[item]['name']}]"
            if parts:
                parts[-1] += label
            else:
                parts.append(label)
            node = node[item] if isinstance(node, list) and 0 <= item < len(node) else None
        else:
            parts.append(str(item))
            node = node.get(item) if isinstance(node, dict) else None
    return ".".join(parts)


_FIXES = {
    "missing": "add it to the study config",
    "extra_forbidden": "remove it or check its spelling",
    "greater_than": "raise it",
    "greater_than_equal": "raise it",
    "less_than": "lower it",
    "less_than_equal": "lower it",
    "literal_error": "use one of the allowed values",
    "finite_number": "give a finite number (not inf or nan)",
    "string_pattern_mismatch": f"use {_MATERIAL_RULE}",
    # strict types (TOML's own): say how to write the value
    "int_type": "write a whole number without quotes (e.g. 12)",
    "float_type": "write a number without quotes (e.g. 0.5)",
    "bool_type": "write true or false (without quotes)",
    "string_type": "write it as text in quotes",
    "list_type": "write an array in brackets (e.g. [1.0, 2.0])",
    "tuple_type": "write an array of two numbers (e.g. [0.1, 0.2])",
    "dict_type": "write a table (a [NAME] section or NAME = { key = value })",
    "model_type": "write a table (a [NAME] section or NAME = { key = value })",
    "model_attributes_type": "write a table (a [NAME] section or NAME = { key = value })",
}
# Why a bound is where it is (said with the error).
_WHY = {
    "density_kg_m3": "kg/m^3: osmium, the densest element, has 22 590 (fresh tea leaves ~850); check the unit",
    "shear_modulus_pa": "Pa: diamond, the stiffest solid, has ~0.5e12; check the unit",
}


def _from_validation_error(error: ValidationError, data: Any, model: type[BaseModel] | None = None) -> DemcalError:
    """The first pydantic error as one DemcalError naming the dotted field; `model` (default
    StudyConfig) is the one validated, whose names an unknown key may have meant."""
    errors = error.errors(include_url=False)
    first = errors[0]
    field = _dotted(tuple(first["loc"]), data) or "config"
    message = first["msg"].removeprefix("Value error, ")
    fix = _FIXES.get(first["type"])
    if first["type"] == "missing" and field == "target":
        message, fix = "missing", "add a [target] table with angle_deg = the physical repose angle (e.g. 32.62)"
    elif first["type"] == "missing" and field == "factors":
        message, fix = "missing", "add [[factors]] tables with name, low and high (e.g. the paper's Table 2)"
    elif first["type"] == "extra_forbidden":
        key = str(first["loc"][-1])
        message = "unknown key" + did_you_mean(key, fields_at(model or StudyConfig, tuple(first["loc"])[:-1]))
        if len(first["loc"]) > 1 and key in StudyConfig.model_fields:
            fix = (f"'{key}' is a top-level key: in TOML, move it above the first [table] header "
                   "(keys after a header belong to that table)")
    if first["type"] in ("less_than_equal", "greater_than") and str(first["loc"][-1]) in _WHY:
        fix = _WHY[str(first["loc"][-1])]
    text = f"{message}; {fix}" if fix else message
    if len(errors) > 1:
        text += f" (and {len(errors) - 1} more problem(s) after this one)"
    return DemcalError(text, field=field)


# --- semantic checks pydantic cannot do alone -------------------------------------------


def allowed_factor_names(materials: list[str], particle: str) -> list[str]:
    """Pair parameters `{a}_{b}_{property}` with a = particle material, b any material."""
    return pair_parameter_names(particle, materials)


# Physical limits of each contact property (what a step or an optimum may never leave).
PHYSICAL_LIMITS = {
    "restitution": (1e-4, 1.0),
    "static_friction": (0.0, 10.0),
    "rolling_friction": (0.0, 10.0),
}


def physical_limits(name: str) -> tuple[float, float]:
    for prop, limits in PHYSICAL_LIMITS.items():
        if name.endswith(prop):
            return limits
    return (-math.inf, math.inf)


def _check_semantics(cfg: StudyConfig) -> None:
    materials = list(cfg.materials) or [cfg.study.particle_material, cfg.study.wall_material]
    if cfg.materials and cfg.study.particle_material not in cfg.materials:
        raise DemcalError(
            f"'{cfg.study.particle_material}' is not among materials {sorted(cfg.materials)}; "
            "add a [materials.NAME] table or set study.particle_material",
            field="study.particle_material",
        )
    allowed = allowed_factor_names(materials, cfg.study.particle_material)
    seen: set[str] = set()
    for factor in cfg.factors:
        field = f"factors[{factor.name}].name"
        if factor.name not in allowed:
            raise DemcalError(f"unknown factor '{factor.name}'; use one of: {', '.join(allowed)}", field=field)
        if factor.name in seen:
            raise DemcalError(f"factor '{factor.name}' is listed twice; keep one [[factors]] table per name", field=field)
        seen.add(factor.name)
        low_limit, high_limit = physical_limits(factor.name)
        if factor.low < low_limit or factor.high > high_limit:
            raise DemcalError(
                f"range {factor.low}..{factor.high} leaves the physical limits {low_limit}..{high_limit}; narrow it",
                field=f"factors[{factor.name}]",
            )
    if len(cfg.factors) < 2:
        raise DemcalError("a screening needs at least 2 factors; add [[factors]] tables", field="factors")
    # a Plackett-Burman design: a multiple of 4 runs; its effects' p-values need one residual
    # degree of freedom beyond the mean and the factors' effects
    fewest = len(cfg.factors) + 2
    if cfg.screening.runs % 4 != 0 or cfg.screening.runs < fewest:
        enough = 4 * -(-fewest // 4)
        raise DemcalError(
            f"a Plackett-Burman design has a multiple of 4 runs, and at least {fewest} for {len(cfg.factors)} "
            f"factors (the mean, one effect each and one residual degree of freedom for the p-values); got "
            f"{cfg.screening.runs}, set {enough} or more (the paper: 12 for 6 factors)",
            field="screening.runs",
        )
    names = set(cfg.factor_names)
    for section, mapping in (
        ("steepest_ascent.step_sizes", cfg.steepest_ascent.step_sizes),
        ("steepest_ascent.start", cfg.steepest_ascent.start),
        ("steepest_ascent.path", cfg.steepest_ascent.path),
        ("box_behnken.levels", cfg.box_behnken.levels),
    ):
        for key in mapping:
            if key not in names:
                raise DemcalError(f"'{key}' is not a study factor; use one of: {', '.join(cfg.factor_names)}", field=f"{section}.{key}")
    for key in cfg.screening.significant or []:
        if key not in names:
            raise DemcalError(f"'{key}' is not a study factor; use one of: {', '.join(cfg.factor_names)}", field="screening.significant")
    if cfg.screening.significant is not None and len(set(cfg.screening.significant)) < 2:
        raise DemcalError("needs at least 2 factors (a response-surface design in one factor is not supported); "
                          "list two or more", field="screening.significant")
    sc = cfg.screening
    if sc.min_significant > len(cfg.factors):
        raise DemcalError(f"{sc.min_significant} is more than the {len(cfg.factors)} factors; lower it",
                          field="screening.min_significant")
    if sc.selection == "top_k" and "top_k" in sc.model_fields_set and sc.top_k > len(cfg.factors):
        raise DemcalError(f"top_k = {sc.top_k} is more than the {len(cfg.factors)} factors; lower it",
                          field="screening.top_k")
    if sc.max_significant is not None and sc.max_significant < sc.min_significant:
        raise DemcalError(f"max_significant = {sc.max_significant} is below min_significant = {sc.min_significant}; "
                          "raise it or lower min_significant", field="screening.max_significant")
    if cfg.verification.test == "equivalence" and cfg.verification.alpha >= 0.5:
        raise DemcalError("an equivalence test takes alpha < 0.5; lower it", field="verification.alpha")
    from demcal.study.strategies import check_strategy

    check_strategy(cfg)
    for name, material in cfg.materials.items():
        field = f"materials.{name}"
        if material.lab_result is not None:
            path = cfg.resolve_path(material.lab_result)
            if not path.is_file():
                raise DemcalError(f"lab result file {path} does not exist; give the JSON `demcal lab --json` wrote", field=f"{field}.lab_result")
        else:
            for key in ("density_kg_m3", "shear_modulus_pa", "poisson_ratio"):
                if getattr(material, key) is None:
                    raise DemcalError(f"missing; give {key} or lab_result = 'path/to/lab.json'", field=f"{field}.{key}")
    from demcal.particles.builtin import BUILTIN_NAMES as BUILTIN_TEMPLATES  # the shipped leaf templates

    for index, template in enumerate(cfg.templates):
        field = f"templates[{template.name}]"
        if template.file is not None:
            path = cfg.resolve_path(template.file)
            if not path.is_file():
                raise DemcalError(f"template file {path} does not exist; give an existing .npz or EDEM .csv", field=f"{field}.file")
        elif template.name not in BUILTIN_TEMPLATES:
            raise DemcalError(
                f"unknown template '{template.name}'; use a built-in one ({', '.join(BUILTIN_TEMPLATES)}) or give file = 'leaf.npz'",
                field=f"{field}.name",
            )
    _check_rig(cfg)
    _check_runner(cfg.runner)
    if cfg.runner == DEFAULT_RUNNER and cfg.rig is None:
        raise DemcalError("missing; the study needs a rig: rig = 'repose-quick' (a preset), 'inclined-plane' (a rig), "
                          "'my-rig.toml' or an inline [rig] table", field="rig")
    if cfg.runner == DEFAULT_RUNNER:
        from demcal.study.context import study_rig

        rig = study_rig(cfg)[0]
        if cfg.response is not None:
            rig.check_response(cfg.response, field="response")
        if "response" in cfg.runner_options:
            rig.check_response(str(cfg.runner_options["response"]), field="runner_options.response")


def _check_rig(cfg: StudyConfig) -> None:
    """A rig reference names a registered rig, a preset or an existing file; a [rig] table's kind a rig."""
    from demcal.rigs import registry

    known = f"rigs: {', '.join(registry.rig_names())}; presets: {', '.join(sorted(registry.presets()))}"
    if isinstance(cfg.rig, str):
        if not (cfg.resolve_path(cfg.rig).is_file() or cfg.rig in registry.rig_names()
                or registry.preset_owner(cfg.rig) is not None):
            raise DemcalError(f"rig config {cfg.resolve_path(cfg.rig)} does not exist; give a rig's name, a preset, "
                              f"a rig TOML or an inline [rig] table ({known})", field="rig")
    elif isinstance(cfg.rig, dict):
        kind, base = cfg.rig.get("kind"), cfg.rig.get("base")
        if kind is not None and kind not in registry.rig_names():
            raise DemcalError(f"no rig named {kind!r}; {known}", field="rig.kind")
        if base is not None and not (cfg.resolve_path(str(base)).is_file() or registry.preset_owner(str(base))):
            raise DemcalError(f"{base!r} is neither a file nor a preset; {known}", field="rig.base")
        owner = registry.preset_owner(str(base)) if base is not None else None
        if kind is not None and owner is not None and owner != kind:
            raise DemcalError(f"preset {base!r} is a {owner!r} config, not {kind!r}; use one of {kind!r}'s presets "
                              "or drop kind", field="rig.base")


def _check_runner(spec: str) -> Any:
    """The runner function `spec` ('module:function') names; a DemcalError naming `runner` if there is none."""
    if spec.count(":") != 1:
        raise DemcalError(f"'{spec}' is not 'module:function'; e.g. runner = 'mypackage.rigs:run_test'", field="runner")
    module_name, function_name = spec.split(":")
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise DemcalError(f"cannot import module '{module_name}' ({exc}); install it or fix the name", field="runner") from None
    function = getattr(module, function_name, None)
    if not callable(function):
        raise DemcalError(f"module '{module_name}' has no function '{function_name}'; fix the name", field="runner")
    return function


def check_runner_options(spec: str, options: dict[str, Any]) -> None:
    """Every run calls runner(params, seed, out_dir, **options): a misspelt option would fail each run,
    so it is said before any (study.context.simulation_context calls this with the options passed)."""
    function = _check_runner(spec)
    function_name = spec.split(":")[1]
    names = dict(options)
    try:
        signature = inspect.signature(function)
    except (TypeError, ValueError):  # a builtin or C function without a signature: the runs will tell
        return
    try:
        signature.bind_partial({}, 0, Path("."))
    except TypeError as exc:
        raise DemcalError(f"{function_name}() cannot be called as runner(params, seed, out_dir, **runner_options) "
                          f"({exc}); give it that signature", field="runner") from None
    try:
        signature.bind({}, 0, Path("."), **names)
    except TypeError as exc:
        takes = [p.name for p in list(signature.parameters.values())[3:]
                 if p.kind in (p.POSITIONAL_OR_KEYWORD, p.KEYWORD_ONLY)]
        accepts_any = any(p.kind is p.VAR_KEYWORD for p in signature.parameters.values())
        unknown = [k for k in names if k not in takes] if not accepts_any else []
        if unknown:
            raise DemcalError(f"{function_name}() takes no option '{unknown[0]}' (its options: "
                              f"{', '.join(takes) or 'none'}); remove it or fix its spelling",
                              field=f"runner_options.{unknown[0]}") from None
        raise DemcalError(f"runner_options do not fit {function_name}() ({exc}); give the options it takes",
                          field="runner_options") from None
    _check_option_types(function, function_name, names)


def _check_option_types(function: Any, function_name: str, options: dict[str, Any]) -> None:
    """A runner option whose value cannot be its annotated type (noise_sd = "two", or "2" in quotes
    for a float) would fail every run or compute with text: said before any, naming the option."""
    import typing

    from pydantic import TypeAdapter, ValidationError

    try:
        hints = typing.get_type_hints(function)
    except Exception:  # an annotation that does not resolve here: the runs will tell
        return
    for name, value in options.items():
        if name not in hints or hints[name] is Any:
            continue
        try:
            adapter = TypeAdapter(hints[name])
        except Exception:  # an annotation pydantic cannot check
            continue
        expected = getattr(hints[name], "__name__", None) or str(hints[name]).replace("typing.", "")
        try:
            read = adapter.validate_python(value)
        except ValidationError as exc:
            problem = exc.errors()[0].get("msg", "wrong type")
            raise DemcalError(f"{function_name}() takes {name}: {expected}, got {value!r} ({problem}); give a "
                              f"value of that type", field=f"runner_options.{name}") from None
        if isinstance(value, str) and isinstance(read, (bool, int, float)):  # TOML "2": the runner gets text
            raise DemcalError(f"{function_name}() takes {name}: {expected}, got the text {value!r}; write it "
                              f"without quotes ({name} = {value})", field=f"runner_options.{name}")


# --- loading -------------------------------------------------------------------------------


def parse_study_config(data: dict[str, Any], base_dir: str | Path = ".") -> StudyConfig:
    """Validate a config mapping (as read from TOML); raise DemcalError on the first problem."""
    try:
        cfg = StudyConfig.model_validate({**data, "base_dir": str(base_dir)})
    except ValidationError as error:
        raise _from_validation_error(error, data) from None
    _check_semantics(cfg)
    return cfg


def load_study_config(path: str | Path) -> StudyConfig:
    """Read and validate a study TOML file; relative paths inside resolve from its folder."""
    path = Path(path)
    if not path.exists() and not path.is_symlink():
        raise DemcalError(f"study config {path} does not exist; give a TOML file (e.g. examples/tea-quick.toml)", field="CONFIG")
    text = read_text(path, field="CONFIG", what="study config TOML")  # directory, binary, not UTF-8: named
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DemcalError(f"{path} is not valid TOML ({exc}); fix the syntax", field="CONFIG") from None
    return parse_study_config(data, base_dir=path.resolve().parent)


def config_hash(value: Any) -> str:
    """Stable SHA-256 of a JSON-able value (sorted keys) -- run identity and config identity."""
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()
