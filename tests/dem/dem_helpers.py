"""Small helpers shared by the engine tests (analytic Hertz theory lives in the tests)."""

from __future__ import annotations

import math

import numpy as np
from scipy.integrate import quad

from demcal.dem import Interaction, Material, ModelBuilder, plate_mesh


def hertz_impact(e_star: float, r_star: float, m_star: float, v: float) -> dict:
    """Hertz theory of an elastic normal impact at relative speed v (Johnson 1985, sec. 11.4)."""
    # maximum overlap from energy balance: 1/2 m* v^2 = 8/15 E* sqrt(R*) d^2.5
    d_max = (15.0 * m_star * v * v / (16.0 * e_star * math.sqrt(r_star))) ** 0.4
    f_max = 4.0 / 3.0 * e_star * math.sqrt(r_star) * d_max ** 1.5
    # contact duration t_c = 2 d_max / v * int_0^1 dx / sqrt(1 - x^2.5)
    integral, _ = quad(lambda x: 1.0 / math.sqrt(1.0 - x ** 2.5), 0.0, 1.0)
    return {"overlap": d_max, "force": f_max, "duration": 2.0 * d_max / v * integral}


def youngs_star(e1, nu1, e2=None, nu2=None) -> float:
    if e2 is None:
        return 1.0 / ((1 - nu1 ** 2) / e1)
    return 1.0 / ((1 - nu1 ** 2) / e1 + (1 - nu2 ** 2) / e2)


def sphere_mass(radius: float, density: float) -> float:
    return 4.0 / 3.0 * math.pi * radius ** 3 * density


def plate_builder(material: Material, interaction: Interaction, gravity=(0.0, 0.0, -9.81), size=1.0,
                  divisions: int = 1, wall_material: Material | None = None) -> ModelBuilder:
    """A builder with one material and a flat plate at z = 0 (optionally of another material)."""
    b = ModelBuilder(gravity=gravity)
    b.add_material(material)
    wall_mat = material.name
    if wall_material is not None and wall_material.name != material.name:
        b.add_material(wall_material)
        wall_mat = wall_material.name
        b.set_interaction(material.name, wall_mat, interaction)
    b.set_interaction(material.name, material.name, interaction)
    b.add_wall("plate", plate_mesh("plate", (-size, -size), (size, size), 0.0, wall_mat, divisions), material=wall_mat)
    return b


def static_overlap(e_star: float, radius: float, weight: float) -> float:
    # Hertz: W = 4/3 E* sqrt(R) d^1.5
    return (weight / (4.0 / 3.0 * e_star * math.sqrt(radius))) ** (2.0 / 3.0)


def rigid(name: str = "rigid") -> Material:
    """A wall material stiff enough to count as rigid (E* = E_sphere / (1 - nu^2) to 1e-9)."""
    return Material(name, 1000.0, 1e20, 0.25)


__all__ = ["hertz_impact", "youngs_star", "sphere_mass", "plate_builder", "static_overlap", "rigid", "np"]
