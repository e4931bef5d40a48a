"""Intrinsic properties of fresh tea leaves from bench readings: Eq. 1-4 of the seed paper.

SI inside; CSV columns carry their unit in the name (``mass_g``, ``diameter_mm``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from demcal.errors import DemcalError, warn

DENSITY_COLUMNS = ("mass_g", "water_volume_ml", "total_volume_ml")
COMPRESSION_COLUMNS = ("diameter_mm", "length_mm", "force_n", "length_change_mm", "diameter_change_mm")
# Osmium, the densest element: no true density can exceed it.
DENSEST_MATERIAL_KG_M3 = 22_590.0
# True densities of agricultural materials (leaves, stalks, grains, seeds, fruit) lie well inside this.
PLAUSIBLE_DENSITY_KG_M3 = (100.0, 3000.0)
# Diamond's Young's modulus (~1.2 TPa): no material is stiffer.
STIFFEST_MODULUS_PA = 1.2e12


# Eq. 1 of the seed paper: rho = M / (V1 - V0)
def true_density(mass_kg, water_volume_m3, total_volume_m3):
    """True density by water displacement, kg/m^3."""
    return np.asarray(mass_kg, float) / (np.asarray(total_volume_m3, float) - np.asarray(water_volume_m3, float))


# Eq. 2 of the seed paper: E = F / (A * epsilon)
def elastic_modulus(force_n, area_m2, strain):
    """Elastic modulus from a uniaxial compression test, Pa."""
    return np.asarray(force_n, float) / (np.asarray(area_m2, float) * np.asarray(strain, float))


# Eq. 3 of the seed paper: G = E / (2 (1 + mu))
def shear_modulus(elastic_modulus_pa, poisson_ratio):
    """Shear modulus of an isotropic material, Pa."""
    return np.asarray(elastic_modulus_pa, float) / (2.0 * (1.0 + np.asarray(poisson_ratio, float)))


# Eq. 4 of the seed paper: mu = |eps_2| / |eps_1|, eps_2 = dd/d0 (transverse), eps_1 = dl/l0 (axial)
def poisson_ratio(length_change, initial_length, diameter_change, initial_diameter):
    """Poisson's ratio from the axial and transverse strains of the compressed stem."""
    axial = np.abs(np.asarray(length_change, float)) / np.asarray(initial_length, float)
    transverse = np.abs(np.asarray(diameter_change, float)) / np.asarray(initial_diameter, float)
    return transverse / axial


# circular stem cross-section: A = pi d^2 / 4
def stem_cross_section_area(diameter_m):
    return math.pi * np.asarray(diameter_m, float) ** 2 / 4.0


@dataclass(frozen=True)
class Summary:
    """Mean, sample standard deviation (n - 1) and count over repeats."""

    mean: float
    sd: float
    count: int

    @classmethod
    def of(cls, values) -> "Summary":
        v = np.asarray(values, float).ravel()
        return cls(float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else float("nan"), int(v.size))

    def to_dict(self) -> dict:
        return {"mean": self.mean, "sd": None if math.isnan(self.sd) else self.sd, "count": self.count}


@dataclass(frozen=True)
class DensityResult:
    samples: tuple[str, ...]
    density_kg_m3: np.ndarray
    density: Summary


@dataclass(frozen=True)
class CompressionResult:
    samples: tuple[str, ...]
    elastic_modulus_pa: np.ndarray
    poisson_ratio: np.ndarray
    shear_modulus_pa: np.ndarray
    elastic_modulus: Summary
    poisson: Summary
    shear_modulus: Summary


@dataclass(frozen=True)
class LabProperties:
    """What the DEM model needs from the bench: density, E, G, Poisson's ratio (SI)."""

    density: Summary | None = None
    elastic_modulus: Summary | None = None
    shear_modulus: Summary | None = None
    poisson_ratio: Summary | None = None

    def to_dict(self) -> dict:
        out = {}
        for key, unit in (("density", "kg_m3"), ("elastic_modulus", "pa"), ("shear_modulus", "pa"),
                          ("poisson_ratio", None)):
            s = getattr(self, key)
            if s is not None:
                out[f"{key}_{unit}" if unit else key] = s.to_dict()
        return out

    def to_material(self, name: str = "tea"):
        """A ``demcal.dem.Material`` with the mean density, shear modulus and Poisson's ratio."""
        if self.density is None or self.shear_modulus is None or self.poisson_ratio is None:
            raise DemcalError("needs density and compression readings for a material", field="lab")
        from demcal.dem import Material

        return Material(name=name, density=self.density.mean, shear_modulus=self.shear_modulus.mean,
                        poisson_ratio=self.poisson_ratio.mean)


def _samples(table) -> tuple[str, ...]:
    if "sample" in table.header:
        j = table.header.index("sample")
        return tuple(r[j].strip() if j < len(r) else "" for r in table.rows)
    return tuple(str(i + 1) for i in range(table.n_rows))


def _positive(values, name, path, what: str = ""):
    bad = np.nonzero(~(values > 0))[0]
    if bad.size:
        about = f" ({what})" if what else ""
        raise DemcalError(f"data row {int(bad[0]) + 1} of {path} holds {values[bad[0]]:g}; it must be > 0{about}",
                          field=f"column {name}")


def _finite_results(values, name, path, column, upper=None, what=""):
    """Row-wise results (a modulus) must be finite and, with ``upper``, not beyond it."""
    ok = np.isfinite(values) & ((values <= upper) if upper is not None else True)
    bad = np.nonzero(~ok)[0]
    if bad.size:
        i = int(bad[0])
        raise DemcalError(f"data row {i + 1} of {path} gives {name} {values[i]:.3g}{what}; check the readings "
                          "and their units (mm, N)", field=f"column {column}")


def density_from_table(table) -> DensityResult:
    """Eq. 1 per sample from columns mass_g, water_volume_ml (V0), total_volume_ml (V1).

    A density that cannot be (not finite, denser than osmium: the volume difference is below
    any reading's resolution) is an error; one outside the range of agricultural materials a
    DemcalWarning (check the units: grams and millilitres).
    """
    mass = table.column("mass_g")
    v0 = table.column("water_volume_ml")
    v1 = table.column("total_volume_ml")
    _positive(mass, "mass_g", table.path)
    _positive(v0, "water_volume_ml", table.path, what="the water volume before the leaves go in")
    bad = np.nonzero(~(v1 > v0))[0]
    if bad.size:
        i = int(bad[0])
        raise DemcalError(f"data row {i + 1} of {table.path}: total volume {v1[i]:g} mL must exceed the water "
                          f"volume {v0[i]:g} mL (leaves immersed)", field="column total_volume_ml")
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        rho = true_density(mass * 1e-3, v0 * 1e-6, v1 * 1e-6)
    bad = np.nonzero(~(np.isfinite(rho) & (rho <= DENSEST_MATERIAL_KG_M3)))[0]
    if bad.size:
        i = int(bad[0])
        raise DemcalError(
            f"data row {i + 1} of {table.path}: {mass[i]:g} g in V1 - V0 = {v1[i] - v0[i]:.3g} mL gives a density of "
            f"{rho[i]:.3g} kg/m^3, denser than osmium ({DENSEST_MATERIAL_KG_M3:g} kg/m^3, the densest element); "
            "check mass_g (grams) and the two volume readings (millilitres)", field="column mass_g")
    lo, hi = PLAUSIBLE_DENSITY_KG_M3
    odd = np.nonzero((rho < lo) | (rho > hi))[0]
    if odd.size:
        i = int(odd[0])
        warn(f"data row {i + 1} of {table.path} gives {rho[i]:.5g} kg/m^3 ({odd.size} of {rho.size} rows outside "
             f"{lo:g}-{hi:g} kg/m^3, the range of agricultural materials); check the units: mass in g, volumes in mL",
             field="column mass_g")
    return DensityResult(_samples(table), rho, Summary.of(rho))


def compression_from_table(table) -> CompressionResult:
    """Eq. 2-4 per stem segment from diameter_mm, length_mm, force_n, length_change_mm,
    diameter_change_mm (area = stem cross-section pi d0^2 / 4, strain = dl / l0)."""
    cols = {c: table.column(c) for c in COMPRESSION_COLUMNS}
    for c in ("diameter_mm", "length_mm", "force_n", "length_change_mm"):
        _positive(cols[c], c, table.path)
    d0 = cols["diameter_mm"] * 1e-3
    l0 = cols["length_mm"] * 1e-3
    dl = cols["length_change_mm"] * 1e-3
    dd = cols["diameter_change_mm"] * 1e-3
    bad = np.nonzero(dl >= l0)[0]
    if bad.size:
        raise DemcalError(f"data row {int(bad[0]) + 1} of {table.path}: the length change must be smaller "
                          "than the length", field="column length_change_mm")
    with np.errstate(over="ignore", divide="ignore", invalid="ignore"):
        e = elastic_modulus(cols["force_n"], stem_cross_section_area(d0), dl / l0)
        mu = poisson_ratio(dl, l0, dd, d0)
    _finite_results(e, "an elastic modulus of", table.path, "force_n", STIFFEST_MODULUS_PA,
                    f" Pa, stiffer than diamond ({STIFFEST_MODULUS_PA:g} Pa)")
    bad = np.nonzero(~((mu > 0) & (mu < 0.5)))[0]
    if bad.size:
        i = int(bad[0])
        raise DemcalError(f"data row {i + 1} of {table.path} gives Poisson's ratio {mu[i]:.3g}, outside (0, 0.5) "
                          "of an isotropic solid; check diameter_change_mm and length_change_mm",
                          field="column diameter_change_mm")
    g = shear_modulus(e, mu)
    return CompressionResult(_samples(table), e, mu, g, Summary.of(e), Summary.of(mu), Summary.of(g))


def read_lab_csv(path):
    """DensityResult or CompressionResult, by the CSV's columns."""
    from demcal.doe.table import read_table

    table = read_table(path)
    if all(c in table.header for c in DENSITY_COLUMNS):
        return density_from_table(table)
    if all(c in table.header for c in COMPRESSION_COLUMNS):
        return compression_from_table(table)
    raise DemcalError(
        f"{path} has columns {', '.join(table.header)}; a density sheet needs {', '.join(DENSITY_COLUMNS)} "
        f"and a compression sheet needs {', '.join(COMPRESSION_COLUMNS)}", field="file")


def properties_from_csv(paths) -> LabProperties:
    """Combine one density sheet and/or one compression sheet into LabProperties."""
    if isinstance(paths, (str, Path)):
        paths = [paths]
    density = comp = None
    for p in paths:
        r = read_lab_csv(p)
        if isinstance(r, DensityResult):
            if density is not None:
                raise DemcalError("give one density sheet only", field="file")
            density = r
        else:
            if comp is not None:
                raise DemcalError("give one compression sheet only", field="file")
            comp = r
    return LabProperties(
        density=density.density if density else None,
        elastic_modulus=comp.elastic_modulus if comp else None,
        shear_modulus=comp.shear_modulus if comp else None,
        poisson_ratio=comp.poisson if comp else None)
