"""The calibrated parameter set in the formats DEM users paste into their tools.

- TOML and JSON (demcal's own, also readable by `demcal repose --set` users);
- an EDEM-style material and interaction table (CSV, EDEM's column names);
- a LIGGGHTS input snippet (`fix property/global` lines; pair matrices `peratomtypepair`).

Everything that reaches these files is checked first: material names are names
(:data:`NAME_PATTERN`, so a name cannot smuggle a command into the LIGGGHTS script or a
table into the TOML), values are finite numbers, and free text (notes) is written on
comment lines with its newlines removed. The TOML is written by a TOML writer (tomli-w).

Rolling friction: demcal's default law is EDEM's type A, a torque mu_r |Fn| R_i against a
sphere's own spin (R_i: centre to contact, the sphere radius). LIGGGHTS' `rolling_friction
cdt` applies mu_r |Fn| R* against the pair's relative spin, with R* = r_i r_j / (r_i + r_j)
between spheres (r/2 for equal ones) and R* = r_i against a wall (LIGGGHTS-PUBLIC 3.8,
src/rolling_model_cdt.h). For the same torque on a sphere rolling over a resting neighbour,
the LIGGGHTS coefficient is therefore 2 mu_r between equal spheres and mu_r against a wall.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path

from demcal.dem.materials import CONTACT_PROPERTIES
from demcal.errors import DemcalError, one_line, prepare_output_dir, write_atomic

MATERIAL_PROPERTIES = ("density_kg_m3", "shear_modulus_pa", "poisson_ratio")
# LIGGGHTS refuses a coefficient of restitution <= 0.05 (measured; see docs/report.md).
LIGGGHTS_MIN_RESTITUTION = 0.05
# A material (or parameter) name: a letter, then letters, digits, '_' or '-'. Nothing else can reach
# a LIGGGHTS script line, a TOML key or a CSV cell.
NAME_PATTERN = r"[A-Za-z][A-Za-z0-9_-]*"
_NAME = re.compile(NAME_PATTERN)
# EDEM type A lever R (sphere radius) -> LIGGGHTS cdt lever R*: R/2 between equal spheres, R at a wall.
CDT_FACTOR_SPHERE_SPHERE = 2.0
CDT_FACTOR_SPHERE_WALL = 1.0
ROLLING_MODELS = ("A", "cdt")


def check_name(name: object, what: str) -> str:
    """``name`` if it matches NAME_PATTERN, else a DemcalError naming the rule."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        raise DemcalError(f"{name!r} is not a valid name: use a letter, then letters, digits, '_' or '-' "
                          f"(pattern {NAME_PATTERN}); names are written into LIGGGHTS scripts and TOML",
                          field=what)
    return name


def _finite(value: object, what: str) -> float:
    try:
        v = float(value)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise DemcalError(f"must be a number, got {value!r}", field=what) from None
    if not math.isfinite(v):
        raise DemcalError(f"must be a finite number, got {v}; the calibration did not produce a usable value",
                          field=what)
    return v


@dataclass(frozen=True)
class ParameterSet:
    """Intrinsic parameters per material and contact parameters per material pair (SI).

    ``rolling_model``: the rolling-friction law the values were calibrated with ("A" = EDEM
    type A, demcal's default; "cdt" = LIGGGHTS' law). ``wall_materials``: the materials of
    walls (meshes) rather than particles; None infers them as the materials that have no
    interaction with themselves (tea-tea exists, pvc-pvc does not: pvc is the wall).
    """

    materials: dict[str, dict[str, float]]  # name -> density_kg_m3, shear_modulus_pa, poisson_ratio
    interactions: dict[tuple[str, str], dict[str, float]]  # (a, b) -> restitution, static_friction, rolling_friction
    calibrated: tuple[str, ...] = ()  # parameter names the study calibrated (the rest: middle levels)
    notes: tuple[str, ...] = ()
    rolling_model: str = "A"
    wall_materials: tuple[str, ...] | None = None

    def __post_init__(self) -> None:
        materials = {}
        for name, values in self.materials.items():
            check_name(name, "materials")
            missing = [k for k in MATERIAL_PROPERTIES if k not in values]
            if missing:
                raise DemcalError(f"needs {', '.join(MATERIAL_PROPERTIES)}; missing {', '.join(missing)}",
                                  field=f"materials.{name}")
            materials[name] = {k: _finite(v, f"materials.{name}.{k}") for k, v in values.items()}
        interactions = {}
        for (a, b), props in self.interactions.items():
            check_name(a, "interactions")
            check_name(b, "interactions")
            unknown = sorted(set(props) - set(CONTACT_PROPERTIES))
            if unknown:
                raise DemcalError(f"unknown contact properties {unknown}; use {', '.join(CONTACT_PROPERTIES)}",
                                  field=f"interactions.{a}_{b}")
            interactions[(a, b)] = {k: _finite(v, f"{a}_{b}_{k}") for k, v in props.items()}
        for name in self.calibrated:
            check_name(name, "calibrated")
        if self.rolling_model not in ROLLING_MODELS:
            raise DemcalError(f"must be one of {ROLLING_MODELS} to be exported, got {self.rolling_model!r}",
                              field="rolling_model")
        walls = self.wall_materials
        if walls is None:
            walls = tuple(m for m in materials if (m, m) not in interactions)
        for name in walls:
            check_name(name, "wall_materials")
        object.__setattr__(self, "materials", materials)
        object.__setattr__(self, "interactions", interactions)
        object.__setattr__(self, "calibrated", tuple(self.calibrated))
        object.__setattr__(self, "notes", tuple(one_line(n) for n in self.notes))
        object.__setattr__(self, "wall_materials", tuple(walls))

    @staticmethod
    def from_study(materials: dict[str, dict[str, float]], parameters: dict[str, float],
                   calibrated: list[str] | tuple[str, ...] = (), notes: tuple[str, ...] = (),
                   rolling_model: str = "A", wall_materials: tuple[str, ...] | None = None) -> "ParameterSet":
        """Split `{a}_{b}_{property}` names into material pairs.

        The pair is found among the known materials (so a name may contain '_', as long as
        only one pair of materials spells the parameter); names of materials not listed are
        split at the first '_'.
        """
        pairs: dict[tuple[str, str], dict[str, float]] = {}
        for name, value in parameters.items():
            check_name(name, "parameters")
            for prop in CONTACT_PROPERTIES:
                if name.endswith("_" + prop):
                    stem = name[: -len(prop) - 1]
                    found = [(a, b) for a in materials for b in materials if f"{a}_{b}" == stem]
                    if len(found) > 1:
                        raise DemcalError(f"the materials {sorted({m for p in found for m in p})} spell it in "
                                          f"{len(found)} ways; rename a material so that each parameter names one pair",
                                          field=name)
                    a, b = found[0] if found else stem.partition("_")[::2]
                    if not a or not b:
                        raise DemcalError(f"names no material pair; write it as MATERIAL_MATERIAL_{prop}", field=name)
                    pairs.setdefault((a, b), {})[prop] = value
        return ParameterSet({k: dict(v) for k, v in materials.items()}, pairs, tuple(calibrated), tuple(notes),
                            rolling_model, wall_materials)

    def youngs_modulus(self, material: str) -> float:
        m = self.materials[material]
        # Isotropic elasticity: E = 2 G (1 + nu)
        return 2.0 * m["shear_modulus_pa"] * (1.0 + m["poisson_ratio"])

    def flat(self) -> dict[str, float]:
        return {f"{a}_{b}_{p}": v for (a, b), props in self.interactions.items() for p, v in props.items()}

    def is_wall(self, material: str) -> bool:
        return material in (self.wall_materials or ())


def to_json(params: ParameterSet) -> str:
    data = {
        "materials": params.materials,
        "interactions": {f"{a}_{b}": props for (a, b), props in params.interactions.items()},
        "parameters": params.flat(),
        "calibrated": list(params.calibrated),
        "notes": list(params.notes),
        "rolling_model": params.rolling_model,
        "wall_materials": list(params.wall_materials or ()),
    }
    return json.dumps(data, indent=2, sort_keys=True, allow_nan=False) + "\n"


def to_toml(params: ParameterSet) -> str:
    """A TOML document: [materials.NAME] and [interactions] with the six-style parameter names."""
    import tomli_w

    rolling = {"A": "EDEM type A (torque mu_r |Fn| R against each sphere's spin), demcal's default",
               "cdt": "LIGGGHTS cdt (torque mu_r |Fn| R* against the pair's relative spin)"}[params.rolling_model]
    header = ["# Calibrated DEM parameter set written by demcal (SI units; names as in the study factors)",
              f"# rolling friction calibrated with {rolling}"]
    header += [f"# {note}" for note in params.notes]  # one line each (ParameterSet strips newlines)
    body = tomli_w.dumps({"calibrated": list(params.calibrated), "materials": params.materials,
                          "interactions": params.flat()})
    return "\n".join(header) + "\n" + body


def to_edem_csv(params: ParameterSet) -> str:
    """EDEM's Materials and Interactions panels as one CSV (its field names as headers)."""
    buffer = io.StringIO()
    writer = csv.writer(buffer)
    writer.writerow(["Type", "Material", "Material 2", "Poisson's Ratio", "Shear Modulus (Pa)", "Density (kg/m3)",
                     "Coefficient of Restitution", "Coefficient of Static Friction", "Coefficient of Rolling Friction"])
    for name, m in params.materials.items():
        writer.writerow(["Material", name, "", f"{m['poisson_ratio']:.6g}", f"{m['shear_modulus_pa']:.6g}",
                         f"{m['density_kg_m3']:.6g}", "", "", ""])
    for (a, b), props in params.interactions.items():
        writer.writerow(["Interaction", a, b, "", "", "", *(f"{props[p]:.6g}" if p in props else ""
                                                             for p in CONTACT_PROPERTIES)])
    return buffer.getvalue()


def _pair_value(params: ParameterSet, a: str, b: str, prop: str) -> float | None:
    for key in ((a, b), (b, a)):
        if key in params.interactions and prop in params.interactions[key]:
            return params.interactions[key][prop]
    return None


def cdt_rolling_factor(params: ParameterSet, a: str, b: str) -> float:
    """LIGGGHTS cdt coefficient / calibrated coefficient for the pair (a, b).

    Type A (lever R) -> cdt (lever R*): x 2 between two particle materials (equal spheres,
    R* = R/2), x 1 against a wall material (R* = R). Calibrated with cdt already: x 1.
    """
    if params.rolling_model == "cdt" or params.is_wall(a) or params.is_wall(b):
        return CDT_FACTOR_SPHERE_WALL
    return CDT_FACTOR_SPHERE_SPHERE


def to_liggghts(params: ParameterSet) -> str:
    """`fix property/global` lines for LIGGGHTS' granular Hertz model, atom types in material order.

    Young's modulus and Poisson's ratio are per atom type; restitution, friction and rolling
    friction are per type pair (symmetric matrices, row by row). Rolling friction is converted
    to `rolling_friction cdt`'s lever arm (module docstring). A pair the study did not calibrate
    (e.g. wall-wall) takes the value of a calibrated pair and is marked so. The only commands are
    the five `fix mN all property/global` lines; everything else is a comment.
    """
    names = list(params.materials)
    n = len(names)
    if n == 0:
        raise DemcalError("no materials to export", field="materials")
    lines = ["# LIGGGHTS (3.x) material parameters calibrated by demcal",
             "# atom types: " + ", ".join(f"{i + 1} = {name}" for i, name in enumerate(names)),
             "# pair_style gran model hertz tangential history rolling_friction cdt",
             f"fix m1 all property/global youngsModulus peratomtype {' '.join(f'{params.youngs_modulus(m):.6g}' for m in names)}",
             "fix m2 all property/global poissonsRatio peratomtype "
             + " ".join(f"{params.materials[m]['poisson_ratio']:.6g}" for m in names)]
    keywords = (("coefficientRestitution", "restitution", "m3"), ("coefficientFriction", "static_friction", "m4"),
                ("coefficientRollingFriction", "rolling_friction", "m5"))
    filled: list[str] = []
    low_restitution: list[str] = []
    converted: list[str] = []
    for keyword, prop, fix_id in keywords:
        values = []
        for a in names:
            for b in names:
                value = _pair_value(params, a, b, prop)
                if value is None:
                    # an uncalibrated pair: borrow any calibrated pair that shares a material
                    candidates = [v for (x, y), props in params.interactions.items() if prop in props
                                  for v in [props[prop]] if a in (x, y) or b in (x, y)]
                    value = candidates[0] if candidates else 0.0
                    filled.append(f"{prop} {a}-{b}")
                elif prop == "rolling_friction" and names.index(a) <= names.index(b):
                    factor = cdt_rolling_factor(params, a, b)
                    converted.append(f"{a}-{b} {value:.6g} -> {value * factor:.6g}" if factor != 1
                                     else f"{a}-{b} {value:.6g} unchanged")
                if prop == "rolling_friction":
                    value *= cdt_rolling_factor(params, a, b)
                if prop == "restitution" and value <= LIGGGHTS_MIN_RESTITUTION:
                    low_restitution.append(f"{a}-{b} = {value:g}")
                values.append(f"{value:.6g}")
        lines.append(f"fix {fix_id} all property/global {keyword} peratomtypepair {n} {' '.join(values)}")
    if params.rolling_model == "A" and converted:
        walls = ", ".join(params.wall_materials or ()) or "none"
        lines.append("# rolling friction converted from EDEM type A (lever R) to cdt (lever R* = R/2 between equal "
                     f"spheres, R at a wall; wall materials: {walls}): " + "; ".join(sorted(set(converted))))
    if filled:
        lines.append("# not calibrated, copied from a calibrated pair: " + ", ".join(sorted(set(filled))))
    if low_restitution:
        lines.append("# WARNING: LIGGGHTS requires coefficientRestitution > 0.05; raise "
                     + ", ".join(sorted(set(low_restitution))) + " to e.g. 0.0501 before running")
    return "\n".join(one_line(line) for line in lines) + "\n"


def write_exports(params: ParameterSet, directory: str | Path) -> dict[str, Path]:
    """Write the four exports into ``directory``; each file appears whole or not at all."""
    directory = prepare_output_dir(directory, field="exports")
    texts = {"toml": ("calibrated.toml", to_toml(params)), "json": ("calibrated.json", to_json(params)),
             "edem_csv": ("calibrated-edem.csv", to_edem_csv(params)),
             "liggghts": ("calibrated-liggghts.in", to_liggghts(params))}
    return {key: write_atomic(directory / name, text) for key, (name, text) in texts.items()}
