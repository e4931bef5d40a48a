"""Chung & Ooi (2011), Granular Matter 13:643-656, benchmark tests 1-3 against Hertz theory."""

from __future__ import annotations

import math

import numpy as np
import pytest

from demcal.dem import Interaction, Material, ModelBuilder, Simulation

from dem_helpers import hertz_impact, plate_builder, rigid, sphere_mass, youngs_star


def _measure_two_spheres(material: Material, radius: float, speed: float, steps_per_contact: int = 1500):
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(material)
    b.set_interaction(material.name, material.name, Interaction(1.0, 0.0, 0.0))
    gap = 1e-6
    b.add_spheres([[-radius - gap, 0, 0], [radius + gap, 0, 0]], radius, material.name,
                  velocities=[[speed, 0, 0], [-speed, 0, 0]])
    theory = hertz_impact(youngs_star(material.youngs_modulus, material.poisson_ratio, material.youngs_modulus,
                                      material.poisson_ratio),
                          radius / 2, sphere_mass(radius, material.density) / 2, 2 * speed)
    sim = Simulation(b.finalize(), dt=theory["duration"] / steps_per_contact)
    d_max = f_max = 0.0
    in_contact = 0
    for _ in range(int(1.3 * steps_per_contact)):
        sim.step()
        x = sim.positions()[:, 0]
        overlap = 2 * radius - (x[1] - x[0])
        d_max = max(d_max, overlap)
        f_max = max(f_max, abs(sim.forces()[0, 0]))
        in_contact += int(sim.forces()[0, 0] != 0.0)
    return theory, d_max, f_max, in_contact * sim.dt, sim.velocities()[:, 0]


@pytest.mark.parametrize("material", [
    Material.from_youngs_modulus("glass", 2800.0, 48e9, 0.20),
    Material.from_youngs_modulus("limestone", 2500.0, 20e9, 0.25),
], ids=["glass", "limestone"])
def test_1_two_identical_spheres_elastic_normal_impact(material):
    theory, d_max, f_max, duration, v_after = _measure_two_spheres(material, 0.010, 10.0)
    assert d_max == pytest.approx(theory["overlap"], rel=0.01)
    assert f_max == pytest.approx(theory["force"], rel=0.01)
    assert duration == pytest.approx(theory["duration"], rel=0.01)
    # elastic: the spheres leave with the speed they came (sign reversed)
    assert v_after == pytest.approx([-10.0, 10.0], rel=0.01)


def _drop_on_rigid_plane(material: Material, radius: float, speed: float, restitution: float = 1.0,
                         wall: Material | None = None, steps_per_contact: int = 1000):
    inter = Interaction(restitution, 0.0, 0.0)
    b = plate_builder(material, inter, gravity=(0.0, 0.0, 0.0), size=4 * radius,
                      wall_material=wall if wall is not None else rigid())
    b.add_spheres([[0.0, 0.0, radius * (1 + 1e-5)]], radius, material.name, velocities=[[0.0, 0.0, -speed]])
    wall_mat = wall if wall is not None else rigid()
    e_star = youngs_star(material.youngs_modulus, material.poisson_ratio, wall_mat.youngs_modulus,
                         wall_mat.poisson_ratio)
    theory = hertz_impact(e_star, radius, sphere_mass(radius, material.density), speed)
    sim = Simulation(b.finalize(), dt=theory["duration"] / steps_per_contact)
    d_max = f_max = 0.0
    in_contact = 0
    for _ in range(int(1.4 * steps_per_contact)):
        sim.step()
        overlap = radius - sim.positions()[0, 2]
        d_max = max(d_max, overlap)
        fz = sim.forces()[0, 2]
        f_max = max(f_max, fz)
        in_contact += int(fz != 0.0)
    return theory, d_max, f_max, in_contact * sim.dt, sim.velocities()[0, 2]


@pytest.mark.parametrize("material", [
    Material.from_youngs_modulus("al_alloy", 2699.0, 70e9, 0.30),
    Material.from_youngs_modulus("mg_alloy", 1800.0, 40e9, 0.35),
], ids=["al_alloy", "mg_alloy"])
def test_2_sphere_on_rigid_plane_elastic_normal_impact(material):
    theory, d_max, f_max, duration, v_after = _drop_on_rigid_plane(material, 0.10, 0.2)
    assert d_max == pytest.approx(theory["overlap"], rel=0.01)
    assert f_max == pytest.approx(theory["force"], rel=0.01)
    assert duration == pytest.approx(theory["duration"], rel=0.01)
    assert v_after == pytest.approx(0.2, rel=0.01)


@pytest.mark.parametrize("material", [
    Material.from_youngs_modulus("al_oxide", 4000.0, 380e9, 0.23),
    Material.from_youngs_modulus("cast_iron", 7000.0, 100e9, 0.25),
], ids=["al_oxide", "cast_iron"])
@pytest.mark.parametrize("restitution", [0.2, 0.4, 0.6, 0.8, 1.0])
def test_3_normal_impact_with_damping_restitution(material, restitution):
    # wall of the same material as the sphere; the coefficient of restitution is v_out / v_in
    _, _, _, _, v_after = _drop_on_rigid_plane(material, 0.0025, 3.9, restitution, wall=material,
                                               steps_per_contact=400)
    assert v_after / 3.9 == pytest.approx(restitution, rel=0.01)


def _cuda_available() -> bool:
    import warp as wp

    wp.init()
    return wp.get_cuda_device_count() > 0


@pytest.mark.cuda
@pytest.mark.skipif(not _cuda_available(), reason="needs a CUDA device")
def test_cuda_graph_path_gives_the_cpu_collision():
    # same Hertz collision on the GPU (graph-captured substeps) and on the CPU
    material = Material.from_youngs_modulus("glass", 2800.0, 48e9, 0.20)
    results = {}
    for device in ("cpu", "cuda"):
        b = ModelBuilder(gravity=(0.0, 0.0, -9.81))
        b.add_material(material)
        b.set_interaction("glass", "glass", Interaction(0.5, 0.3, 0.01))
        b.add_spheres([[-0.0101, 0, 0], [0.0101, 0, 0]], 0.01, "glass", velocities=[[1.0, 0, 0], [-1.0, 0, 0]])
        sim = Simulation(b.finalize(device=device), dt=2e-7, graph_steps=20)
        sim.step(2000)
        results[device] = sim.velocities()
    np.testing.assert_allclose(results["cuda"], results["cpu"], rtol=1e-4, atol=1e-6)
