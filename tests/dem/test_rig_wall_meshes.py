"""Cylinder and plate meshes checked against plane geometry (apothem, closed ring, normals)."""

import math

import numpy as np
import pytest
import trimesh

from demcal.dem.walls import auto_height_segments, corner_excess, cylinder_mesh
from demcal.dem.walls import square_plate_mesh as plate_mesh


def test_cylinder_facets_sit_at_inner_radius_and_ring_is_closed():
    r, h, n = 0.05, 0.2, 128
    mesh = cylinder_mesh(r, h, segments=n, height_segments=10)
    tm = trimesh.Trimesh(mesh.vertices, mesh.faces, process=False)
    # facet centres: distance to axis equals the apothem r (polygon geometry)
    centres = mesh.vertices[mesh.faces].mean(axis=1)
    # two triangles per quad; the quad centre is on the apothem, triangle centroids are at
    # (2 cos(pi/n) ... ) -> check the quad midpoints instead: edge midpoints of vertical edges
    verts_r = np.hypot(mesh.vertices[:, 0], mesh.vertices[:, 1])
    assert np.allclose(verts_r, r / math.cos(math.pi / n))
    # closed ring: an open tube has Euler characteristic 0 and exactly two boundary loops
    assert tm.euler_number == 0
    edges = tm.edges_sorted
    unique, counts = np.unique(edges, axis=0, return_counts=True)
    boundary = unique[counts == 1]
    assert boundary.shape[0] == 2 * n  # top and bottom circles only
    zb = mesh.vertices[boundary].reshape(-1, 3)[:, 2]
    assert set(np.round(zb, 9)) == {0.0, round(h, 9)}
    assert np.all(counts <= 2)
    # normals point inward: towards the axis
    normals = mesh.face_normals()
    radial = centres[:, :2] / np.linalg.norm(centres[:, :2], axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", normals[:, :2], radial) < -0.99)
    assert np.allclose(normals[:, 2], 0.0, atol=1e-12)
    # the closest wall point to the axis at any facet is exactly the inner radius
    pq = trimesh.proximity.ProximityQuery(tm)
    probe = np.array([[0.0, 0.0, 0.1]])
    _, dist, _ = pq.on_surface(probe)
    assert dist[0] == pytest.approx(r, rel=1e-9)


def test_cylinder_height_and_default_segments():
    mesh = cylinder_mesh(0.05, 0.2, segments=128)
    assert mesh.vertices[:, 2].min() == 0.0 and mesh.vertices[:, 2].max() == pytest.approx(0.2)
    rings = auto_height_segments(0.05, 0.2, 128)
    facet_w = 2 * 0.05 * math.tan(math.pi / 128)
    assert 0.2 / rings <= 4 * facet_w + 1e-12
    assert mesh.faces.shape[0] == 2 * 128 * rings
    # corner excess of 128 segments on 50 mm: R (sec(pi/n) - 1) ~ 0.015 mm
    assert corner_excess(0.05, 128) == pytest.approx(0.05 * (1 / math.cos(math.pi / 128) - 1))
    assert corner_excess(0.05, 128) < 0.1 * 0.25e-3


def test_plate_is_square_and_faces_up():
    plate = plate_mesh(0.5, z=0.0, divisions=4)
    assert np.allclose(plate.vertices[:, :2].min(axis=0), -0.25)
    assert np.allclose(plate.vertices[:, :2].max(axis=0), 0.25)
    assert np.allclose(plate.face_normals(), [0, 0, 1])
    tm = trimesh.Trimesh(plate.vertices, plate.faces, process=False)
    assert tm.area == pytest.approx(0.25)
