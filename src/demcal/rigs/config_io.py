"""What every rig config shares: bounded fields with their reasons, the one material model, errors
as one DemcalError per field, ``--set`` overrides, merging and TOML reading.

A rig's config is a pydantic model of sections (``ConfigSection``); a field's upper bound carries
``why`` (``bounded(..., why=...)``), which the error message repeats. ``validation_error`` turns
pydantic's first error into one DemcalError naming the dotted field and the fix.
"""

from __future__ import annotations

import tomllib
import typing
from pathlib import Path
from typing import Any, Mapping

from pydantic import BaseModel, ConfigDict, Field, ValidationError

from demcal.errors import DemcalError, closest, did_you_mean, read_text


class ConfigSection(BaseModel):
    # allow_inf_nan=False: `gt=0` alone lets inf through (an inf density ran a whole study before failing).
    model_config = ConfigDict(extra="forbid", validate_assignment=True, allow_inf_nan=False)


def bounded(default: Any = ..., *, why: str, **bounds: Any) -> Any:
    """A Field with bounds and the reason for them; the reason is part of the error message."""
    return Field(default, json_schema_extra={"why": why}, **bounds)


DENSITY_REASON = "kg/m^3; osmium, the densest element, has 22 590"
MODULUS_REASON = "Pa; diamond, the stiffest solid, has a shear modulus of ~0.5e12"
# Material names reach the engine, pictures and exports (LIGGGHTS scripts): a name, not free text.
MATERIAL_NAME_PATTERN = r"^[A-Za-z][A-Za-z0-9_-]*$"


class MaterialConfig(ConfigSection):
    """Intrinsic material parameters (paper Table 2), SI: what the engine's Material takes."""

    name: str = bounded(pattern=MATERIAL_NAME_PATTERN, max_length=64,
                        why="a letter, then letters, digits, '_' or '-' (it names the material in the exports)")
    density: float = bounded(gt=0, le=22590.0, description="kg/m^3", why=DENSITY_REASON)
    shear_modulus: float = bounded(gt=0, le=1e12, description="Pa", why=MODULUS_REASON)
    poisson_ratio: float = Field(gt=-1.0, lt=0.5)

    def to_material(self):
        """The engine's Material of these values."""
        from demcal.dem.materials import Material

        return Material(self.name, self.density, self.shear_modulus, self.poisson_ratio)


class FieldError(ValueError):
    """A cross-field check failure that knows which field to blame."""

    def __init__(self, field: str, message: str):
        self.field = field
        super().__init__(message)


# --------------------------------------------------------------------------------------
# Loading, overrides, error translation


def validation_error(exc: ValidationError, model: type[BaseModel]) -> DemcalError:
    """The first pydantic error of ``model`` as one DemcalError naming the dotted field and the fix."""
    err = exc.errors()[0]
    loc = ".".join(str(part) for part in err.get("loc", ()))
    ctx_exc = (err.get("ctx") or {}).get("error")
    if isinstance(ctx_exc, FieldError):
        return DemcalError(str(ctx_exc), field=ctx_exc.field)
    msg = err.get("msg", "invalid value")
    if msg.startswith("Value error, "):
        msg = msg[len("Value error, ") :]
    kind = err.get("type", "")
    ctx = err.get("ctx") or {}
    why = _bound_reason(model, err.get("loc", ())) if kind in _BOUND_ERRORS else None
    if kind == "finite_number":
        msg = "must be a finite number (not inf or nan)"
    elif kind in _BOUND_WORDS and kind in ctx_keys(ctx):
        msg = f"must be {_BOUND_WORDS[kind]} {ctx[_BOUND_KEYS[kind]]:g}"
    elif kind in ("string_pattern_mismatch", "string_too_long") and why:
        msg = f"must be {why}"
    if kind == "missing":
        msg = "is required but missing; add it to the config"
    elif kind == "extra_forbidden":
        loc_parts = tuple(err.get("loc", ()))
        hint = did_you_mean(str(loc_parts[-1]), fields_at(model, loc_parts[:-1])) if loc_parts else ""
        if loc_parts and not hint:  # a key of another section: the full path of the setting it names
            hint = _path_meant(str(loc_parts[-1]), model)
        msg = f"is not a known setting{hint}; check the spelling (the rig's docs list the keys)"
    elif "input" in err and kind not in ("model_type",) and not isinstance(err["input"], (dict, list)):
        # (a whole table's check names its own values: the table itself is not repeated)
        msg = f"{msg}, got {err['input']!r}"
    if why and kind in ("less_than", "less_than_equal"):  # an upper bound says why it is there
        msg = f"{msg} ({why})"
    return DemcalError(msg, field=loc or None)


_BOUND_ERRORS = {"less_than", "less_than_equal", "string_pattern_mismatch", "string_too_long"}
_BOUND_WORDS = {"greater_than": ">", "greater_than_equal": ">=", "less_than": "<", "less_than_equal": "<="}
_BOUND_KEYS = {"greater_than": "gt", "greater_than_equal": "ge", "less_than": "lt", "less_than_equal": "le"}


def ctx_keys(ctx: Mapping[str, Any]) -> set[str]:
    """The error kinds whose bound is present in a pydantic error context."""
    return {kind for kind, key in _BOUND_KEYS.items() if key in ctx}


def _walk(root: type[BaseModel], loc) -> tuple[Any, Any] | None:
    """(the model, the field info) at ``loc`` (a path of names and list indices) in ``root``;
    None when the path leaves the model."""
    model: Any = root
    info = None
    for part in loc:
        if isinstance(part, int) or (isinstance(part, str) and part.isdigit()):
            continue  # a list index: stay on the list's item model
        fields = getattr(model, "model_fields", None)
        if not fields or part not in fields:
            return None
        info = fields[part]
        model = _item_model(info.annotation)
    return model, info


def _bound_reason(root: type[BaseModel], loc) -> str | None:
    """The ``why`` of the field at ``loc`` (a path of names and list indices) in ``root``."""
    found = _walk(root, loc)
    if found is None:
        return None
    extra = getattr(found[1], "json_schema_extra", None)
    return extra.get("why") if isinstance(extra, dict) else None


def fields_at(root: type[BaseModel], loc) -> list[str]:
    """The setting names of the table at ``loc`` (a path of names and list indices) in ``root``:
    what an unknown key there could have meant (empty when the path is no table of the model)."""
    found = _walk(root, loc)
    fields = (getattr(found[0], "model_fields", None) or {}) if found is not None else {}
    return [info.alias or name for name, info in fields.items()]


def _path_meant(key: str, model: type[BaseModel]) -> str:
    """' (did you mean SECTION.KEY?)' when ``key`` is (nearly) a setting of another section."""
    try:
        paths = dotted_paths(model)
    except ValidationError:  # a model without defaults for every section: no guess
        return ""
    leaves: dict[str, list[str]] = {}
    for path in paths:
        leaves.setdefault(path.rsplit(".", 1)[-1], []).append(path)
    close = closest(key, list(leaves), n=1, cutoff=0.75)
    return did_you_mean(key, leaves[close[0]][:2], cutoff=0.0) if close else ""


def _item_model(annotation: Any) -> Any:
    """The pydantic model inside ``X``, ``list[X]`` or ``X | None`` (else the annotation)."""
    for arg in typing.get_args(annotation) or (annotation,):
        if isinstance(arg, type) and issubclass(arg, BaseModel):
            return arg
        inner = _item_model(arg) if typing.get_args(arg) else None
        if inner is not None and isinstance(inner, type) and issubclass(inner, BaseModel):
            return inner
    return annotation


def dotted_paths(model: type[BaseModel], base: Mapping[str, Any] | None = None) -> list[str]:
    """Every dotted leaf path of ``model`` (its defaults, or ``base``), sections' None fields included."""
    data = model().model_dump(mode="python") if base is None else dict(base)
    paths: list[str] = []

    def walk(prefix: str, node: Any) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(f"{prefix}.{key}" if prefix else key, value)
        else:
            paths.append(prefix)

    walk("", data)
    # Every field of a section, including ones whose default is None.
    extra = [
        f"{section}.{field}"
        for section, sub in model.model_fields.items()
        if hasattr(sub.annotation, "model_fields")
        for field, info in sub.annotation.model_fields.items()  # type: ignore[union-attr]
        if not hasattr(info.annotation, "model_fields")
    ]
    return sorted(set(paths) | set(extra))


def parse_override_value(text: str) -> Any:
    """A ``--set`` value: TOML syntax (numbers, true/false, "strings", [lists]); else a bare string."""
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def parse_override_pairs(pairs: list[str] | None) -> dict[str, Any]:
    """``["a.b=1", "tea_tea_static_friction=0.9"]`` -> dict; a pair without '=' is an error."""
    out: dict[str, Any] = {}
    for pair in pairs or []:
        key, sep, value = pair.partition("=")
        if not sep or not key.strip():
            raise DemcalError(f"expected KEY=VALUE, got {pair!r}", field="--set")
        out[key.strip()] = parse_override_value(value.strip())
    return out


def deep_merge(base: dict[str, Any], top: Mapping[str, Any]) -> dict[str, Any]:
    """``top``'s keys over ``base``'s, tables merged recursively (``base`` is updated in place)."""
    for key, value in top.items():
        if isinstance(value, Mapping) and isinstance(base.get(key), dict):
            base[key] = deep_merge(base[key], value)
        else:
            base[key] = value
    return base


def has_a_value(node: Any) -> bool:
    """True if the TOML tree sets at least one key to a value (empty tables do not count)."""
    if isinstance(node, dict):
        return any(has_a_value(v) for v in node.values())
    if isinstance(node, list):
        return len(node) > 0
    return True



def read_toml(path: str | Path, field: str = "config", what: str = "rig TOML") -> dict[str, Any]:
    """A TOML file as a dict, or one DemcalError (missing, unreadable, not TOML)."""
    text = read_text(Path(path), field=field, what=what)
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DemcalError(f"not valid TOML ({exc}); fix the syntax", field=str(path)) from None


def set_dotted(data: dict[str, Any], path: str, value: Any, key: str | None = None) -> None:
    """``data[a][b][c] = value`` for ``path`` "a.b.c" (tables created; a value on the way is an error)."""
    node: Any = data
    parts = path.split(".")
    for depth, part in enumerate(parts[:-1]):
        if not isinstance(node, dict):
            raise DemcalError(f"{'.'.join(parts[:depth])} is a value, not a table, so {key or path!r} cannot be set",
                              field=key or path)
        node = node.setdefault(part, {})
    if not isinstance(node, dict):
        raise DemcalError(f"{'.'.join(parts[:-1])} is a value, not a table, so {key or path!r} cannot be set",
                          field=key or path)
    node[parts[-1]] = value
