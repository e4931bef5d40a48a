"""Materials and material-pair interactions as EDEM defines them (SI units).

A :class:`Material` carries the intrinsic parameters (density, shear modulus, Poisson's
ratio); an :class:`Interaction` carries the contact parameters of one material pair
(coefficient of restitution, static friction, rolling friction). The pure functions
below turn them into the effective quantities of the Hertz-Mindlin (no slip) model.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

from demcal.errors import DemcalError


def _require_positive(value: float, field: str, fix: str) -> float:
    value = float(value)
    if not math.isfinite(value) or value <= 0.0:
        raise DemcalError(f"must be > 0, got {value!r}; {fix}", field=field)
    return value


@dataclass(frozen=True)
class Material:
    """Intrinsic parameters of one material: density kg/m^3, shear modulus Pa, Poisson's ratio."""

    name: str
    density: float
    shear_modulus: float
    poisson_ratio: float

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise DemcalError("a material needs a non-empty name", field="material.name")
        _require_positive(self.density, f"material[{self.name}].density", "give the density in kg/m^3")
        _require_positive(self.shear_modulus, f"material[{self.name}].shear_modulus",
                          "give the shear modulus in Pa (e.g. 1e6 for 1 MPa)")
        nu = float(self.poisson_ratio)
        if not (-1.0 < nu < 0.5):
            raise DemcalError(f"must lie in (-1, 0.5), got {nu!r}; set a physical Poisson's ratio",
                              field=f"material[{self.name}].poisson_ratio")

    @property
    def youngs_modulus(self) -> float:
        # isotropic elasticity: E = 2 G (1 + nu)
        return 2.0 * self.shear_modulus * (1.0 + self.poisson_ratio)

    @classmethod
    def from_youngs_modulus(cls, name: str, density: float, youngs_modulus: float,
                            poisson_ratio: float) -> "Material":
        """A material given by Young's modulus instead of the shear modulus."""
        _require_positive(youngs_modulus, f"material[{name}].youngs_modulus", "give Young's modulus in Pa")
        # isotropic elasticity: G = E / (2 (1 + nu))
        return cls(name, density, youngs_modulus / (2.0 * (1.0 + poisson_ratio)), poisson_ratio)


@dataclass(frozen=True)
class Interaction:
    """Contact parameters of one material pair (symmetric), as in EDEM's interaction table."""

    restitution: float
    static_friction: float
    rolling_friction: float

    def __post_init__(self) -> None:
        e = float(self.restitution)
        if not (0.0 < e <= 1.0):
            raise DemcalError(f"must lie in (0, 1], got {e!r}; set a coefficient of restitution "
                              "between 0 (exclusive) and 1", field="interaction.restitution")
        for key in ("static_friction", "rolling_friction"):
            v = float(getattr(self, key))
            if not math.isfinite(v) or v < 0.0:
                raise DemcalError(f"must be >= 0, got {v!r}; set a non-negative coefficient",
                                  field=f"interaction.{key}")


class ContactProperty(str, enum.Enum):
    """The three contact parameters of a material pair, in EDEM's (and the paper's Table 2) order."""

    RESTITUTION = "restitution"
    STATIC_FRICTION = "static_friction"
    ROLLING_FRICTION = "rolling_friction"


# The names of the contact properties, in Table 2 order (restitution, static, rolling friction).
CONTACT_PROPERTIES: tuple[str, ...] = tuple(p.value for p in ContactProperty)


def contact_parameter_name(first: str, second: str, prop: str | ContactProperty) -> str:
    """The one spelling of a pair's contact parameter: ``{first}_{second}_{property}``
    (``tea_pvc_static_friction``; the particle material first)."""
    return f"{first}_{second}_{ContactProperty(prop).value}"


def pair_parameter_names(particle: str, others: list[str] | tuple[str, ...]) -> list[str]:
    """``{particle}_{other}_{property}`` for every other material and property, in Table 2 order."""
    return [contact_parameter_name(particle, other, prop) for other in others for prop in CONTACT_PROPERTIES]


def split_contact_parameter(name: str) -> tuple[str, str, str] | None:
    """``tea_pvc_static_friction`` -> ("tea", "pvc", "static_friction"); None if no property ends it.
    Material names may hold '_' themselves: the split is only unique when the pair is known
    (``materials`` of the caller); here the first '_' separates the two names."""
    for prop in CONTACT_PROPERTIES:
        if name.endswith("_" + prop):
            pair = name[: -len(prop) - 1]
            first, sep, second = pair.partition("_")
            if sep and first and second:
                return first, second, prop
    return None


# Plastics are written in capitals (PVC, ABS, ...).
_PLASTICS = {"pvc", "abs", "pe", "pp", "pet", "ptfe", "pmma"}


def contact_parameter_title(name: str) -> str:
    """``tea_pvc_static_friction`` -> "tea-PVC static friction coefficient" (short names in capitals)."""
    parts = split_contact_parameter(name)
    if parts is None:
        return name
    first, second, prop = parts
    shown = [m.upper() if m in _PLASTICS else m for m in (first, second)]
    return f"{shown[0]}-{shown[1]} {prop.replace('_', ' ')} coefficient"


# The seed paper's six factors X1..X6 (Table 2 order): tea-tea, then tea-PVC.
PAPER_FACTOR_NAMES: tuple[str, ...] = tuple(pair_parameter_names("tea", ("tea", "pvc")))
PAPER_CODES: dict[str, str] = {name: f"X{k + 1}" for k, name in enumerate(PAPER_FACTOR_NAMES)}


@dataclass(frozen=True)
class BondParameters:
    """Parallel-bond parameters (EDEM Bonding V2 / Potyondy-Cundall), SI units."""

    normal_stiffness_per_area: float   # Sn, N/m^3 (paper Table 3: 5e9)
    shear_stiffness_per_area: float    # St, N/m^3 (3e9)
    critical_normal_stress: float      # Pa (1.6e9)
    critical_shear_stress: float       # Pa (1.2e9)
    radius_scale: float = 1.0          # bond radius = smaller sphere radius * radius_scale

    def __post_init__(self) -> None:
        for key in ("normal_stiffness_per_area", "shear_stiffness_per_area", "critical_normal_stress",
                    "critical_shear_stress", "radius_scale"):
            _require_positive(getattr(self, key), f"bond_params.{key}", "set a positive value (SI units)")


# Hertz-Mindlin effective Young's modulus: 1/E* = (1-nu1^2)/E1 + (1-nu2^2)/E2
def effective_youngs_modulus(a: Material, b: Material) -> float:
    return 1.0 / ((1.0 - a.poisson_ratio ** 2) / a.youngs_modulus + (1.0 - b.poisson_ratio ** 2) / b.youngs_modulus)


# Hertz-Mindlin (EDEM) effective shear modulus: 1/G* = (2-nu1)/G1 + (2-nu2)/G2
def effective_shear_modulus(a: Material, b: Material) -> float:
    return 1.0 / ((2.0 - a.poisson_ratio) / a.shear_modulus + (2.0 - b.poisson_ratio) / b.shear_modulus)


# EDEM damping ratio: beta = ln e / sqrt(ln^2 e + pi^2)  (<= 0; 0 for e = 1)
def damping_beta(restitution: float) -> float:
    if restitution >= 1.0:
        return 0.0
    ln_e = math.log(restitution)
    return ln_e / math.sqrt(ln_e * ln_e + math.pi * math.pi)


# EDEM Hertz-Mindlin damping prefactor 2 sqrt(5/6) |beta|, so that c = prefactor * sqrt(S m*)
def damping_prefactor(restitution: float) -> float:
    return 2.0 * math.sqrt(5.0 / 6.0) * abs(damping_beta(restitution))


# Rayleigh time step: T_R = pi R sqrt(rho/G) / (0.1631 nu + 0.8766)
def rayleigh_time_step(material: Material, radius: float) -> float:
    return (math.pi * radius * math.sqrt(material.density / material.shear_modulus)
            / (0.1631 * material.poisson_ratio + 0.8766))
