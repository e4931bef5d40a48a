"""Sphere-triangle contact: a shared edge or vertex pushes exactly like a face (never twice)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from demcal.dem import Interaction, Material, ModelBuilder, Simulation, box_mesh, plate_mesh

from dem_helpers import youngs_star

MAT = Material("steel_like", 7800.0, 8e10, 0.3)
WALL = Material("wall", 2000.0, 1e9, 0.3)
R = 0.005
OVERLAP = 2e-5


def _force_on_sphere(xy, divisions=1, overlap=OVERLAP, mesh=None):
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(MAT)
    b.add_material(WALL)
    b.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.3, 0.0))
    b.set_interaction(MAT.name, WALL.name, Interaction(0.5, 0.3, 0.0))
    b.add_wall("plate", mesh or plate_mesh("plate", (-0.02, -0.02), (0.02, 0.02), 0.0, WALL.name, divisions),
               material=WALL.name)
    b.add_spheres([[xy[0], xy[1], R - overlap]], R, MAT.name)
    sim = Simulation(b.finalize(), dt=1e-8)
    sim.step()
    return sim.forces()[0]


def _hertz(overlap=OVERLAP):
    # Hertz: F = 4/3 E* sqrt(R) d^1.5 (sphere on a flat wall of another material)
    e_star = youngs_star(MAT.youngs_modulus, MAT.poisson_ratio, WALL.youngs_modulus, WALL.poisson_ratio)
    return 4.0 / 3.0 * e_star * math.sqrt(R) * overlap ** 1.5


def test_face_contact_matches_hertz():
    f = _force_on_sphere((0.008, -0.004))   # inside one triangle of the two
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    assert abs(f[0]) < 1e-6 * f[2] and abs(f[1]) < 1e-6 * f[2]


@pytest.mark.parametrize("xy", [(0.0, 0.0), (0.005, 0.005), (-0.011, -0.011)], ids=["centre", "mid", "off"])
def test_sphere_on_shared_edge_gets_the_face_force(xy):
    # the plate's two triangles share the diagonal y = x
    f = _force_on_sphere(xy)
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    assert np.hypot(f[0], f[1]) < 1e-5 * f[2]


@pytest.mark.parametrize("xy", [(0.0, 0.0), (0.0004, 0.0001), (-0.0003, 0.0002), (0.0, 0.0002)],
                         ids=["vertex", "near1", "near2", "edge-near-vertex"])
def test_sphere_on_shared_vertex_or_near_it_gets_the_face_force(xy):
    # 2x2 divisions: the centre vertex is shared by six triangles
    f = _force_on_sphere(xy, divisions=2)
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    assert np.hypot(f[0], f[1]) < 1e-5 * f[2]


def test_sphere_near_an_edge_off_the_triangle_is_not_pushed_sideways():
    # projection inside one triangle, 0.04 R from the shared diagonal: the sphere also overlaps the
    # neighbour triangle's edge, which must not count
    f = _force_on_sphere((0.003 + 0.0002 / math.sqrt(2), 0.003 - 0.0002 / math.sqrt(2)))
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    assert np.hypot(f[0], f[1]) < 1e-5 * f[2]


def test_convex_edge_and_concave_corner_count_each_contact_once():
    # sphere resting in the inside corner of a box floor and one side: two faces, two forces
    box = box_mesh("plate", (0.0, -0.02, 0.0), (0.04, 0.02, 0.04), WALL.name)
    b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b.add_material(MAT)
    b.add_material(WALL)
    b.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.3, 0.0))
    b.set_interaction(MAT.name, WALL.name, Interaction(0.5, 0.3, 0.0))
    b.add_wall("box", box, material=WALL.name)
    b.add_spheres([[R - OVERLAP, 0.0, R - OVERLAP]], R, MAT.name)
    sim = Simulation(b.finalize(), dt=1e-8)
    sim.step()
    f = sim.forces()[0]
    assert f[0] == pytest.approx(_hertz(), rel=1e-4)
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    # and on the outside of a convex box edge (a sphere touching only the edge) one edge contact
    b2 = ModelBuilder(gravity=(0.0, 0.0, 0.0))
    b2.add_material(MAT)
    b2.add_material(WALL)
    b2.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.3, 0.0))
    b2.set_interaction(MAT.name, WALL.name, Interaction(0.5, 0.3, 0.0))
    from demcal.dem.walls import as_wall_mesh
    # a closed cube seen from outside: reverse nothing; contact geometry is unsigned
    b2.add_wall("cube", box_mesh("cube", (0.0, 0.0, 0.0), (0.02, 0.02, 0.02), WALL.name, open_top=False),
                material=WALL.name)
    d = (R - OVERLAP) / math.sqrt(2.0)
    b2.add_spheres([[0.02 + d, 0.01, 0.02 + d]], R, MAT.name)
    sim2 = Simulation(b2.finalize(), dt=1e-8)
    sim2.step()
    f2 = sim2.forces()[0]
    assert np.linalg.norm(f2) == pytest.approx(_hertz(), rel=1e-3)
    assert f2[0] == pytest.approx(f2[2], rel=1e-3)


def test_wall_loaded_from_an_stl_file_in_millimetres(tmp_path):
    import trimesh

    from demcal.dem import load_wall_mesh
    from demcal.errors import DemcalError

    plate = trimesh.Trimesh(vertices=[[-20, -20, 0], [20, -20, 0], [20, 20, 0], [-20, 20, 0]],
                            faces=[[0, 1, 2], [0, 2, 3]])
    path = tmp_path / "plate.stl"
    plate.export(path)
    mesh = load_wall_mesh("plate", path, WALL.name, scale=1e-3)
    assert mesh.vertices[:, 0].max() == pytest.approx(0.02)
    f = _force_on_sphere((0.0, 0.0), mesh=mesh)       # on the shared diagonal of the STL's two facets
    assert f[2] == pytest.approx(_hertz(), rel=1e-4)
    with pytest.raises(DemcalError, match="does not exist"):
        load_wall_mesh("plate", tmp_path / "nope.stl", WALL.name)


def test_sphere_near_an_edge_inside_a_finely_faceted_shell_is_pushed_once():
    # inside a 256-facet cylinder the centre of a sphere close to a facet edge projects into both
    # neighbouring facets; it must be pushed by the deeper one only, as by a smooth wall
    from demcal.dem import cylinder_shell_mesh

    segments, r_cyl = 256, 0.02
    shell = cylinder_shell_mesh("plate", r_cyl, 0.02, WALL.name, z_bottom=-0.01, segments=segments)
    apothem = r_cyl * math.cos(math.pi / segments)
    half = math.pi / segments
    for lateral in (0.0, 2e-5, 6e-5, 5e-4):          # distance of the centre from the edge direction, m
        phi = 2 * half + lateral / apothem            # the edge between facets 0 and 1 is at angle 2 pi / 256
        rho = apothem - (R - OVERLAP)
        centre = np.array([rho * math.cos(phi), rho * math.sin(phi), 0.0])
        # overlap with each facet plane, from the mesh geometry (outside the engine)
        overlaps = []
        for k in range(segments):
            mid = (2 * k + 1) * half
            n = np.array([math.cos(mid), math.sin(mid), 0.0])
            overlaps.append(R - (apothem - centre @ n))
        deepest = max(overlaps)
        b = ModelBuilder(gravity=(0.0, 0.0, 0.0))
        b.add_material(MAT)
        b.add_material(WALL)
        b.set_interaction(MAT.name, MAT.name, Interaction(0.5, 0.3, 0.0))
        b.set_interaction(MAT.name, WALL.name, Interaction(0.5, 0.3, 0.0))
        b.add_wall("shell", shell, material=WALL.name)
        b.add_spheres([centre], R, MAT.name)
        sim = Simulation(b.finalize(), dt=1e-8)
        sim.step()
        f = np.linalg.norm(sim.forces()[0])
        assert f == pytest.approx(_hertz(deepest), rel=0.01), lateral
