"""Configuration of the virtual cylinder-lifting repose test (seed paper section 2.6).

Every size, rate, mass, material and interaction parameter of the rig lives here, with
the seed paper's values as defaults (section 2.4: cylinder 100 mm x 200 mm, lift 0.2 m/s;
section 2.5.2: spheres 0.25 mm, contact radius 0.3 mm; Table 2: materials and the middle
levels of the six interaction ranges; Table 3: bond parameters; section 2.6: templates and
mass rates, 55 g).

Keys carry their unit in the name where it is not SI (``cylinder_height_mm``,
``total_mass_g``); everything else is SI. ``ReposeConfig`` accessors convert to SI.

Overrides (design points of a study, ``--set`` on the CLI) are either one of the six
parameter names of the contract (``tea_tea_static_friction``) or a dotted path into the
TOML (``rig.lift_speed``).
"""

from __future__ import annotations

import math
import tomllib
from importlib import resources
from pathlib import Path
from typing import Any, Literal, Mapping

from pydantic import Field, ValidationError, model_validator

from demcal.dem.materials import pair_parameter_names
from demcal.errors import DemcalError, read_text, unknown_name, warn
from demcal.measure.repose import DEFAULT_N_SECTORS
from demcal.rigs.config_io import MATERIAL_NAME_PATTERN, MaterialConfig  # noqa: F401 -- re-exported
from demcal.rigs.config_io import ConfigSection as _Section
from demcal.rigs.config_io import FieldError as _FieldError
from demcal.rigs.config_io import bounded as _limit
from demcal.rigs.config_io import deep_merge, dotted_paths, has_a_value, validation_error
from demcal.rigs.config_io import parse_override_pairs, parse_override_value  # noqa: F401 -- re-exported


def interaction_parameters(particle: str = "tea", wall: str = "pvc") -> dict[str, str]:
    """The six contact parameters named after the config's materials -> their dotted config path:
    ``{particle}_{particle}_*`` -> ``interactions.tea_tea_*``, ``{particle}_{wall}_*`` ->
    ``interactions.tea_pvc_*`` (the sections ``tea`` / ``pvc`` are the particle and wall roles)."""
    slots = pair_parameter_names("tea", ("tea", "pvc"))
    names = pair_parameter_names(particle, (particle, wall))
    return {name: f"interactions.{slot}" for name, slot in zip(names, slots)}


# The six parameter names of the contract (paper Table 2 / X1..X6) -> dotted config path.
INTERACTION_PARAMETERS: dict[str, str] = interaction_parameters()

BUILTIN_PRESETS = ("repose-paper", "repose-quick", "repose-tiny")
# Spheres one repose run may hold (the paper: ~1e6); beyond this no single GPU's memory suffices.
MAX_SPHERES = 5e7


# Reasons shared by several bounds.
_SIM_TIME = "simulated seconds; a repose test settles, lifts and rests in a few"
_LAB_LENGTH = "a lab repose rig is centimetres to decimetres"
_RATE = "kg/s; the paper feeds 55 g at 0.055 kg/s"


class RigConfig(_Section):
    """The hollow PVC cylinder standing on a horizontal plate (paper section 2.4)."""

    cylinder_inner_diameter_mm: float = _limit(100.0, gt=0, le=2000.0, why=_LAB_LENGTH + " (the paper: 100 mm)")
    cylinder_height_mm: float = _limit(200.0, gt=0, le=5000.0, why=_LAB_LENGTH + " (the paper: 200 mm)")
    # Facets round the circumference; the facets' inner (apothem) radius is the inner radius.
    cylinder_segments: int = _limit(128, ge=12, le=4096, why="more facets do not round the tube any further "
                                    "for the pile but slow every wall contact search")
    # Rings of facets along the height; 0 -> chosen so facets are at most ~4x taller than wide.
    cylinder_height_segments: int = _limit(0, ge=0, le=4096, why="more rings only slow the wall contact search")
    # Square plate, side length; it must hold the whole pile (particles leaving it are lost).
    plate_size_mm: float = _limit(500.0, gt=0, le=10000.0, why=_LAB_LENGTH + " (the paper: 500 mm)")
    lift_speed: float = _limit(0.2, gt=0, le=10.0, description="m/s, cylinder lifting speed (paper 0.2 m/s)",
                               why="m/s; the paper lifts at 0.2 m/s; a cylinder pulled faster than 10 m/s throws "
                                   "the particles instead of releasing a pile")
    # The lift ends when the cylinder bottom is this far above the pile top.
    lift_clearance_mm: float = _limit(10.0, ge=0, le=1000.0, why=_LAB_LENGTH)
    # Independent piles in one run: n_piles cylinders in a row along x, each on its own
    # plate_size_mm square, each filled by its own plant (its own seed); the run's angles are
    # the means over the piles (the paper's physical angle is the mean of 10 tests).
    n_piles: int = _limit(1, ge=1, le=16, why="piles of one run side by side; the paper repeats its test 10 times")

    @property
    def cylinder_inner_radius(self) -> float:
        return self.cylinder_inner_diameter_mm * 0.5e-3

    @property
    def cylinder_height(self) -> float:
        return self.cylinder_height_mm * 1e-3


def _tea() -> MaterialConfig:
    return MaterialConfig(name="tea", density=851.4, shear_modulus=3.3e6, poisson_ratio=0.4)


def _pvc() -> MaterialConfig:
    return MaterialConfig(name="pvc", density=1200.0, shear_modulus=1.8e10, poisson_ratio=0.45)


class MaterialsConfig(_Section):
    """``tea`` is the particle material, ``pvc`` the cylinder and plate material.

    For other bulk materials (glass beads, seeds) change ``name`` and the values; the
    section names stay, because the six interaction parameters are named after them.
    """

    tea: MaterialConfig = Field(default_factory=_tea)
    pvc: MaterialConfig = Field(default_factory=_pvc)


_FRICTION = "calibrated static friction coefficients lie between 0 and ~2, Table 2 has 0.6-1.0"
_ROLLING = "rolling friction is a lever arm in sphere radii (torque mu_r Fn R): above 1 it leaves the sphere"


class InteractionsConfig(_Section):
    """Hertz-Mindlin contact parameters; defaults = middle levels of the paper's Table 2 ranges."""

    tea_tea_restitution: float = Field(0.05, gt=0, le=1)  # Table 2: 0.01~0.09
    tea_tea_static_friction: float = _limit(0.9, ge=0, le=10.0, why=_FRICTION)  # Table 2: 0.8~1.0
    tea_tea_rolling_friction: float = _limit(0.105, ge=0, le=1.0, why=_ROLLING)  # Table 2: 0.01~0.2
    tea_pvc_restitution: float = Field(0.105, gt=0, le=1)  # Table 2: 0.01~0.2
    tea_pvc_static_friction: float = _limit(0.7, ge=0, le=10.0, why=_FRICTION)  # Table 2: 0.6~0.8
    tea_pvc_rolling_friction: float = _limit(0.03, ge=0, le=1.0, why=_ROLLING)  # Table 2: 0.01~0.05


_BOND_STIFFNESS = "N/m^3; Table 3 has 3e9-5e9; 1e16 is a million times stiffer"
_BOND_STRESS = "Pa; Table 3 has 1.2e9-1.6e9; 1e13 is stronger than any solid"


class BondsConfig(_Section):
    """Parallel-bond (Bonding V2) parameters of the leaf templates (paper Table 3).

    ``source = "template"`` (default) takes each template's recommended values: Table 3 at
    the paper's 0.25 mm spheres, scaled for coarse spheres so a leaf keeps its bending
    stiffness and breaking moment (docs/particles.md). ``"config"`` uses the values below.
    """

    source: Literal["template", "config"] = "template"
    normal_stiffness_per_area: float = _limit(5e9, gt=0, le=1e16, description="N/m^3", why=_BOND_STIFFNESS)
    shear_stiffness_per_area: float = _limit(3e9, gt=0, le=1e16, description="N/m^3", why=_BOND_STIFFNESS)
    critical_normal_stress: float = _limit(1.6e9, gt=0, le=1e13, description="Pa (1.6e3 MPa)", why=_BOND_STRESS)
    critical_shear_stress: float = _limit(1.2e9, gt=0, le=1e13, description="Pa (1.2e3 MPa)", why=_BOND_STRESS)
    radius_scale: float = _limit(1.0, gt=0, le=10.0, why="a bond wider than 10 sphere radii joins non-neighbours")


class TemplateStream(_Section):
    """One leaf component generated at its own mass rate (paper section 2.6)."""

    name: str
    mass_rate: float = _limit(gt=0, le=100.0, description="kg/s", why=_RATE)
    # A saved template (Template.save npz, or EDEM CSV) instead of the built-in shape.
    file: str | None = None


def _paper_templates() -> list[TemplateStream]:
    return [
        TemplateStream(name="single_bud", mass_rate=0.002),
        TemplateStream(name="one_bud_one_leaf", mass_rate=0.018),
        TemplateStream(name="one_bud_two_leaves", mass_rate=0.035),
    ]


_PARTICLE_SIZE = "mm; agricultural particles are 0.1-50 mm; 100 mm would not fit a repose cylinder"


class SpheresConfig(_Section):
    """Plain spheres instead of leaf templates (glass beads, seeds, benchmarks)."""

    radius_mm: float = _limit(1.0, gt=0, le=100.0, why=_PARTICLE_SIZE)
    # "mono": all radius_mm; "uniform": radius_mm +- radius_spread_mm;
    # "normal": mean radius_mm, sd radius_spread_mm, truncated at +-2 sd.
    distribution: Literal["mono", "uniform", "normal"] = "mono"
    radius_spread_mm: float = _limit(0.0, ge=0, le=100.0, why=_PARTICLE_SIZE)
    mass_rate: float = _limit(0.055, gt=0, le=100.0, description="kg/s", why=_RATE)

    @model_validator(mode="after")
    def _spread_keeps_radius_positive(self) -> "SpheresConfig":
        reach = self.radius_spread_mm * (2.0 if self.distribution == "normal" else 1.0)
        if self.distribution != "mono" and reach >= self.radius_mm:
            raise ValueError(
                f"radius_spread_mm={self.radius_spread_mm} lets radii reach <= 0 "
                f"(radius_mm={self.radius_mm}); use a smaller spread"
            )
        return self

    def radius_bounds(self) -> tuple[float, float]:
        """Smallest and largest radius the distribution can produce, m."""
        if self.distribution == "mono":
            return self.radius_mm * 1e-3, self.radius_mm * 1e-3
        reach = self.radius_spread_mm * (2.0 if self.distribution == "normal" else 1.0)
        return (self.radius_mm - reach) * 1e-3, (self.radius_mm + reach) * 1e-3


class ParticlesConfig(_Section):
    kind: Literal["templates", "spheres"] = "templates"
    # "template": each template's own density (coarse templates carry a mass-matched one, so a
    # leaf weighs what the real one does); "material": materials.tea.density for every sphere.
    density_source: Literal["template", "material"] = "template"
    total_mass_g: float = _limit(55.0, gt=0, le=1e5, why="grams; the paper piles 55 g; 100 kg is no lab test")
    # Template sphere radius and bond-detection (contact) radius (paper section 2.5.2).
    sphere_radius_mm: float = _limit(0.25, gt=0, le=100.0, why=_PARTICLE_SIZE)
    contact_radius_mm: float = _limit(0.3, gt=0, le=200.0, why=_PARTICLE_SIZE)
    templates: list[TemplateStream] = Field(default_factory=_paper_templates)
    spheres: SpheresConfig = Field(default_factory=SpheresConfig)

    @model_validator(mode="after")
    def _check(self) -> "ParticlesConfig":
        if self.kind == "templates":
            if not self.templates:
                raise ValueError("kind='templates' needs at least one [[particles.templates]] entry")
            if self.contact_radius_mm < self.sphere_radius_mm:
                raise ValueError(
                    f"contact_radius_mm={self.contact_radius_mm} is smaller than "
                    f"sphere_radius_mm={self.sphere_radius_mm}; bonds need contact >= physical "
                    "radius (the paper uses 20-30 % larger)"
                )
            names = [t.name for t in self.templates]
            if len(set(names)) != len(names):
                raise ValueError(f"template names repeat: {names}")
        return self

    @property
    def total_mass(self) -> float:
        return self.total_mass_g * 1e-3

    def total_mass_rate(self) -> float:
        if self.kind == "spheres":
            return self.spheres.mass_rate
        return sum(t.mass_rate for t in self.templates)


class FactoryConfig(_Section):
    """Where and how particles are generated (the paper's 'particle plant' above the cylinder)."""

    # "plane": body centres on a horizontal disc; "box": in a cylindrical slab of box_height_mm.
    region: Literal["plane", "box"] = "plane"
    # Height of the generation plane (bottom of the box) above the cylinder top.
    # Negative values put the plant inside the cylinder, above the fill level.
    height_above_cylinder_mm: float = _limit(10.0, ge=-10000.0, le=10000.0, why=_LAB_LENGTH)
    box_height_mm: float = _limit(20.0, gt=0, le=10000.0, why=_LAB_LENGTH)
    # Fraction of the cylinder inner radius that every generated sphere must stay within.
    radius_fraction: float = Field(0.95, gt=0, le=1)
    # "poisson": exponential inter-arrival times per stream; "regular": evenly spaced.
    schedule: Literal["poisson", "regular"] = "poisson"
    initial_speed: float = _limit(0.0, ge=0, le=100.0, description="m/s, downward speed at generation",
                                  why="m/s; particles fed at 100 m/s are shot, not poured")
    max_attempts: int = _limit(200, ge=1, le=1_000_000, why="placement attempts per particle; more only stalls")
    # Minimum clearance between a new sphere and existing ones, in sphere radii.
    clearance_radii: float = _limit(0.05, ge=0, le=100.0, why="in sphere radii")
    insert_interval_s: float = _limit(0.005, gt=0, le=600.0, why=_SIM_TIME)


class PhasesConfig(_Section):
    """fill -> settle -> lift -> rest; what 'settled' / 'at rest' means; time limits."""

    # "kinetic_energy": kinetic energy per unit particle mass (J/kg) below threshold;
    # "max_speed": the fastest sphere slower than max_speed (m/s).
    criterion: Literal["kinetic_energy", "max_speed"] = "kinetic_energy"
    kinetic_energy_per_mass: float = _limit(1e-4, gt=0, le=100.0, description="J/kg",
                                            why="J/kg; 100 J/kg is 14 m/s, no pile at rest")
    max_speed: float = _limit(0.02, gt=0, le=100.0, description="m/s", why="m/s; a pile at rest moves mm/s")
    check_interval_s: float = _limit(0.01, gt=0, le=600.0, why=_SIM_TIME)
    # The criterion must hold at this many consecutive checks.
    hold_checks: int = _limit(3, ge=1, le=100_000, why="consecutive checks")
    fill_time_limit_s: float = _limit(3.0, gt=0, le=600.0, why=_SIM_TIME)
    settle_min_time_s: float = _limit(0.05, ge=0, le=600.0, why=_SIM_TIME)
    settle_time_limit_s: float = _limit(2.0, gt=0, le=600.0, why=_SIM_TIME)
    # Extra time allowed beyond (distance / lift_speed) before the lift counts as failed.
    lift_time_margin_s: float = _limit(0.5, ge=0, le=600.0, why=_SIM_TIME)
    rest_min_time_s: float = _limit(0.1, ge=0, le=600.0, why=_SIM_TIME)
    rest_time_limit_s: float = _limit(3.0, gt=0, le=600.0, why=_SIM_TIME)


class SolverConfig(_Section):
    # Time step, s; None -> rayleigh_fraction of the Rayleigh step (the engine decides).
    dt: float | None = _limit(None, gt=0, le=0.01, why="seconds; DEM steps are micro- to milliseconds; 10 ms "
                              "exceeds the Rayleigh step of any sphere a repose rig holds; leave dt out for 20 % "
                              "of the Rayleigh step")
    rayleigh_fraction: float = Field(0.2, gt=0, le=1)
    # A run that blows up (a sphere far above any plausible speed) is run again from the start at
    # UNSTABLE_STEP_FACTOR x its step, at most this many times (0: fail at once). A pile is chaotic:
    # the rerun is another draw of the same model, not the failed pile repaired; the result says so.
    unstable_retries: int = Field(2, ge=0, le=5)
    device: str = "cpu"
    # Contact detection runs on an axis-aligned box around plate and factory.
    domain_margin_mm: float = _limit(20.0, ge=0, le=10000.0, why=_LAB_LENGTH)
    # Rolling friction law (demcal.dem.Simulation): "A" = EDEM type A (torque against each
    # sphere's own spin, lever R_i); "cdt" = LIGGGHTS 3.8 rolling_friction cdt (against the
    # pair's relative spin, lever R*); "C" = type C (elastic-plastic spring-dashpot); "none".
    rolling_model: Literal["A", "cdt", "C", "none"] = "A"
    # cdt only: cap the torque so it cannot reverse the pair's relative spin within a step
    # (LIGGGHTS has no such cap; False reproduces it).
    rolling_reversal_cap: bool = True


class MeasureConfig(_Section):
    """Options of demcal.measure.measure_repose_angle; None = its defaults (in sphere diameters d:
    bins d/2, slab half-width 2.5 d). Leaf piles are rough on the scale of a leaf: wider slabs
    and bins give a steadier envelope."""

    n_sectors: int = Field(DEFAULT_N_SECTORS, ge=4)  # the measurement's own default
    bin_width_mm: float | None = Field(None, gt=0)
    strip_half_width_mm: float | None = Field(None, gt=0)
    min_points: int = Field(5, ge=3)
    # a flank whose line has R^2 below min_r2, or drops less than min_span_fraction x the pile
    # height (a plateau), is rejected with its reason and left out of every mean
    min_r2: float = Field(0.5, ge=0, lt=1)
    min_span_fraction: float = Field(0.25, ge=0, lt=1)
    # whole-surface reading (angle_cone_deg): wedges of the height map about a fitted cone axis; 0 = off
    n_wedges: int = Field(24, ge=0)

    @model_validator(mode="after")
    def _wedges(self) -> "MeasureConfig":
        if 0 < self.n_wedges < 4:
            raise ValueError(f"n_wedges={self.n_wedges}: use 0 (no whole-surface reading) or at least 4")
        return self


class OutputConfig(_Section):
    pictures: bool = True
    vtu: bool = True  # the final state as VTU (vtu/particles_*.vtu, walls_*.vtu and their .pvd)
    # A time series for ParaView: a VTU frame of particles and walls every this many seconds of
    # simulated time, listed with their times in vtu/particles.pvd and vtu/walls.pvd (the final
    # state is the last frame); > 0 writes it even with vtu = false. 0 -> final state only.
    vtu_every_s: float = _limit(0.0, ge=0, le=600.0, why=_SIM_TIME)


class ReposeConfig(_Section):
    """The whole virtual repose test; defaults are the seed paper's setup."""

    name: str = "repose"
    rig: RigConfig = Field(default_factory=RigConfig)
    materials: MaterialsConfig = Field(default_factory=MaterialsConfig)
    interactions: InteractionsConfig = Field(default_factory=InteractionsConfig)
    bonds: BondsConfig = Field(default_factory=BondsConfig)
    particles: ParticlesConfig = Field(default_factory=ParticlesConfig)
    factory: FactoryConfig = Field(default_factory=FactoryConfig)
    phases: PhasesConfig = Field(default_factory=PhasesConfig)
    solver: SolverConfig = Field(default_factory=SolverConfig)
    measure: MeasureConfig = Field(default_factory=MeasureConfig)
    output: OutputConfig = Field(default_factory=OutputConfig)

    @model_validator(mode="after")
    def _cross_checks(self) -> "ReposeConfig":
        p, ph, rig = self.particles, self.phases, self.rig
        # Time the streams need to deliver the total mass, at their nominal rates.
        fill_time = p.total_mass / p.total_mass_rate()
        if fill_time > ph.fill_time_limit_s:
            raise _FieldError(
                "particles.total_mass_g",
                f"the mass rates ({p.total_mass_rate():.4g} kg/s in all) need {fill_time:.3g} s "
                f"to generate {p.total_mass_g:g} g, more than phases.fill_time_limit_s="
                f"{ph.fill_time_limit_s:g} s; raise the rates or the limit, or lower the mass",
            )
        if rig.plate_size_mm <= rig.cylinder_inner_diameter_mm:
            raise _FieldError(
                "rig.plate_size_mm",
                f"the plate ({rig.plate_size_mm:g} mm) must be wider than the cylinder "
                f"({rig.cylinder_inner_diameter_mm:g} mm) so the pile can spread",
            )
        spheres = self.estimated_sphere_count()
        if spheres > MAX_SPHERES:
            raise _FieldError(
                "particles.total_mass_g",
                f"{p.total_mass_g:g} g of spheres of radius {self.smallest_sphere_radius_mm():g} mm is ~{spheres:.2g} "
                f"spheres, more than {MAX_SPHERES:.0e} (beyond one GPU's memory; the paper's 55 g of 0.25 mm "
                "spheres is ~1e6): lower the mass or use larger spheres",
            )
        largest = self.largest_sphere_radius_mm()
        if rig.cylinder_inner_diameter_mm < 4 * largest:
            raise _FieldError(
                "rig.cylinder_inner_diameter_mm",
                f"{rig.cylinder_inner_diameter_mm:g} mm is narrower than 4 particle diameters "
                f"(largest sphere radius {largest:g} mm); widen the cylinder",
            )
        if self.factory.height_above_cylinder_mm < -rig.cylinder_height_mm:
            raise _FieldError(
                "factory.height_above_cylinder_mm",
                f"{self.factory.height_above_cylinder_mm:g} mm puts the plant below the plate; "
                f"use a value >= -{rig.cylinder_height_mm:g}",
            )
        return self

    def smallest_sphere_radius_mm(self) -> float:
        if self.particles.kind == "spheres":
            return self.particles.spheres.radius_bounds()[0] * 1e3
        return self.particles.sphere_radius_mm

    def estimated_sphere_count(self) -> float:
        """Total mass over the mass of the smallest sphere at the material density: exact for plain
        spheres and for templates at or below the paper's 0.25 mm; coarser templates carry a lower,
        mass-matched density and hold several times more (repose-quick: 350 estimated, ~2900 built)."""
        r = self.smallest_sphere_radius_mm() * 1e-3
        # sphere mass m = rho 4/3 pi r^3
        return self.particles.total_mass / (self.materials.tea.density * 4.0 / 3.0 * math.pi * r**3)

    def largest_sphere_radius_mm(self) -> float:
        if self.particles.kind == "spheres":
            return self.particles.spheres.radius_bounds()[1] * 1e3
        return self.particles.sphere_radius_mm

    def to_toml_dict(self) -> dict[str, Any]:
        return self.model_dump(mode="json", exclude_none=True)


def valid_override_names(base: Mapping[str, Any] | None = None) -> list[str]:
    """All names accepted as override keys: the six parameters and every dotted leaf path."""
    return sorted(set(INTERACTION_PARAMETERS)) + dotted_paths(ReposeConfig, base)


def _material_parameters(data: Mapping[str, Any], overrides: Mapping[str, Any]) -> dict[str, str]:
    """The contact-parameter names of this config (its material names, overrides of them included)."""
    materials = data.get("materials", {}) if isinstance(data.get("materials"), dict) else {}

    def name(role: str, default: str) -> str:
        value = overrides.get(f"materials.{role}.name", (materials.get(role) or {}).get("name", default))
        return value if isinstance(value, str) else default

    return {**INTERACTION_PARAMETERS, **interaction_parameters(name("tea", "tea"), name("pvc", "pvc"))}


def _apply_overrides(data: dict[str, Any], overrides: Mapping[str, Any]) -> dict[str, Any]:
    valid = set(valid_override_names())
    parameters = _material_parameters(data, overrides)
    for key, value in overrides.items():
        path = parameters.get(key, key)
        parts = path.split(".")
        # List entries (templates) are addressed by index: particles.templates.0.mass_rate
        if path not in valid and not _is_list_path(parts):
            own = sorted(set(parameters) - set(INTERACTION_PARAMETERS))
            raise DemcalError(unknown_name("override", key, own + valid_override_names()), field=key)
        node: Any = data
        for depth, part in enumerate(parts[:-1]):
            if isinstance(node, list):
                if int(part) >= len(node):
                    where = ".".join(parts[:depth])
                    raise DemcalError(
                        f"there {'is' if len(node) == 1 else 'are'} only {len(node)} entr"
                        f"{'y' if len(node) == 1 else 'ies'} in {where} (indices 0..{len(node) - 1}), so "
                        f"{key!r} names none; use an index that exists", field=key)
                node = node[int(part)]
            elif isinstance(node, dict):
                node = node.setdefault(part, {})
            else:
                raise DemcalError(f"{'.'.join(parts[:depth])} is a value, not a table, so {key!r} cannot be set",
                                  field=key)
        last = parts[-1]
        if isinstance(node, list):
            node[int(last)] = value
        elif isinstance(node, dict):
            node[last] = value
        else:
            raise DemcalError(f"{'.'.join(parts[:-1])} is a value, not a table, so {key!r} cannot be set", field=key)
    return data


def _is_list_path(parts: list[str]) -> bool:
    return (
        len(parts) == 4
        and parts[0] == "particles"
        and parts[1] == "templates"
        and parts[2].isdigit()
        and parts[3] in TemplateStream.model_fields
    )


def _resolve_path(path: str | Path) -> Path:
    p = Path(path)
    if p.is_dir():
        raise DemcalError(f"{str(path)!r} is a directory; give a repose TOML file or a built-in preset "
                          f"({', '.join(BUILTIN_PRESETS)})", field="config")
    if p.exists():
        return p
    name = p.name.removesuffix(".toml")
    if name in BUILTIN_PRESETS and p.parent == Path("."):
        return Path(str(resources.files("demcal").joinpath("data", "rigs", f"{name}.toml")))
    raise DemcalError(
        f"no such file {str(path)!r}; give a TOML path or a built-in preset "
        f"({', '.join(BUILTIN_PRESETS)})",
        field="config",
    )


def repose_config_from_dict(data: Mapping[str, Any], overrides: Mapping[str, Any] | None = None) -> ReposeConfig:
    """Validate a nested dict (TOML shape) + overrides into a ReposeConfig, or raise DemcalError."""
    import copy

    # Defaults first, the file's values over them (lists replace), then the overrides.
    merged = deep_merge(ReposeConfig().model_dump(mode="python"), copy.deepcopy(dict(data)))
    merged = _apply_overrides(merged, overrides or {})
    try:
        config = ReposeConfig.model_validate(merged)
    except ValidationError as exc:
        raise validation_error(exc, ReposeConfig) from None
    _warn_unused_overrides(config, overrides or {})
    return config


# Settings that only one particle kind reads.
_KIND_ONLY = {"templates": ("particles.templates", "particles.sphere_radius_mm", "particles.contact_radius_mm",
                            "particles.density_source", "bonds."),
              "spheres": ("particles.spheres",)}


def _warn_unused_overrides(config: ReposeConfig, overrides: Mapping[str, Any]) -> None:
    """An override of a setting the chosen particle kind ignores changes nothing: say so."""
    for key in overrides:
        path = INTERACTION_PARAMETERS.get(key, key)
        for kind, prefixes in _KIND_ONLY.items():
            if config.particles.kind != kind and path.startswith(prefixes):
                warn(f"has no effect: particles.kind = {config.particles.kind!r} does not read it "
                     f"(it is a setting of kind {kind!r})", field=key)


def load_repose_config(
    path: str | Path | None = None, overrides: Mapping[str, Any] | None = None
) -> ReposeConfig:
    """Read a repose-test TOML (or a built-in preset name such as ``"repose-quick"``).

    ``path=None`` gives the paper's defaults. ``overrides`` maps parameter names or dotted
    paths to values; an unknown key raises DemcalError listing the valid names.
    """
    data: dict[str, Any] = {}
    if path is not None:
        resolved = _resolve_path(path)
        text = read_text(resolved, field="config", what="repose TOML")
        try:
            data = tomllib.loads(text)
        except tomllib.TOMLDecodeError as exc:
            raise DemcalError(f"not valid TOML ({exc}); fix the syntax", field=str(path)) from None
        if not has_a_value(data):
            raise DemcalError(
                f"{str(path)!r} sets no keys. An empty file is not a quick default: it would mean the paper's full "
                "scale (55 g of 0.25 mm spheres, ~10^6 spheres, days on a CPU). Start from a preset "
                f"({', '.join(BUILTIN_PRESETS)}: `demcal repose repose-quick`) or copy one and change it",
                field="config")
    return repose_config_from_dict(data, overrides)
