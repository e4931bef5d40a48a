"""Mesh filling against analytic lattice counts; bad meshes -> DemcalError."""

import warnings

import numpy as np
import pytest
import trimesh

from demcal.errors import DemcalError, DemcalWarning
from demcal.particles import builtin_mesh_path, build_leaf_template, fill_mesh, find_bonds, lattice_origin, load_mesh
from demcal.particles.fill import principal_axes

R = 0.25e-3
HCP_CELL = 4.0 * np.sqrt(2.0) * R**3  # volume per sphere in close packing (packing fraction pi/sqrt(18))
CUBIC_CELL = (2 * R) ** 3


def test_cube_square_lattice_count_is_exact():
    cube = trimesh.creation.box(extents=[0.01] * 3)  # 10 mm cube
    t = fill_mesh(cube, R, lattice="square")
    assert t.n_spheres == round(1e-6 / CUBIC_CELL) == 8000


def test_cube_hexagonal_lattice_count_within_2pct():
    cube = trimesh.creation.box(extents=[0.01] * 3)
    t = fill_mesh(cube, R, lattice="hexagonal")
    assert abs(t.n_spheres / (1e-6 / HCP_CELL) - 1) < 0.02


@pytest.mark.parametrize("lattice,cell", [("square", CUBIC_CELL), ("hexagonal", HCP_CELL)])
def test_sphere_lattice_count_within_2pct(lattice, cell):
    ball = trimesh.creation.icosphere(subdivisions=5, radius=5e-3)
    t = fill_mesh(ball, R, lattice=lattice, recentre=False)
    expected = 4.0 / 3.0 * np.pi * 5e-3**3 / cell
    assert abs(t.n_spheres / expected - 1) < 0.02
    # every centre inside the ball
    assert np.all(np.linalg.norm(t.centres, axis=1) < 5e-3)


def test_thin_sheet_gets_one_layer_on_mid_surface():
    # 20 x 10 mm sheet, 0.2 mm thick (< one sphere diameter), tilted 30 deg about x and lifted
    slab = trimesh.creation.box(extents=[0.02, 0.01, 0.0002])
    t = fill_mesh(slab, R)
    area_per_sphere = 2 * np.sqrt(3) * R**2  # triangular lattice of spacing 2r
    assert abs(t.n_spheres / (0.02 * 0.01 / area_per_sphere) - 1) < 0.02
    assert np.ptp(t.centres[:, 2]) < 1e-12  # one flat layer at the mid-plane
    tilted = slab.copy()
    rot = trimesh.transformations.rotation_matrix(np.radians(30), [1, 0, 0])
    tilted.apply_transform(rot)
    t2 = fill_mesh(tilted, R)  # aligned by default
    assert abs(t2.n_spheres / t.n_spheres - 1) < 0.02
    assert np.ptp(t2.centres[:, 2]) < 1e-9


def test_shipped_stl_fill_equals_parametric_builder():
    for name in ("single_bud", "one_bud_one_leaf", "one_bud_two_leaves"):
        param = build_leaf_template(name, R, recentre=False)
        scanned = fill_mesh(builtin_mesh_path(name), R, mesh_unit="mm", lattice_origin=lattice_origin(R),
                            align=False, recentre=False)  # in the builder's own frame
        assert scanned.n_spheres == param.n_spheres, name
        assert scanned.n_bonds == param.n_bonds, name
        a = param.centres[np.lexsort(param.centres.T[::-1])]
        b = scanned.centres[np.lexsort(scanned.centres.T[::-1])]
        assert np.max(np.abs(a - b)) < 1e-8


def test_bonds_match_contact_radius_rule_by_brute_force():
    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 3e-3, size=(300, 3))
    radii = rng.uniform(0.2e-3, 0.3e-3, size=300)
    for kw, rc in (({"contact_radius_factor": 1.2}, 1.2 * radii), ({"contact_radius": 0.3e-3}, np.full(300, 0.3e-3))):
        bonds = find_bonds(pts, radii, **kw)
        d = np.linalg.norm(pts[:, None] - pts[None], axis=2)
        i, j = np.nonzero(np.triu(d < rc[:, None] + rc[None, :], k=1))
        assert {tuple(p) for p in bonds.tolist()} == set(zip(i.tolist(), j.tolist()))
    t = build_leaf_template("one_bud_one_leaf", R)
    d = np.linalg.norm(t.centres[:, None] - t.centres[None], axis=2)
    i, j = np.nonzero(np.triu(d < 2 * t.contact_radius, k=1))
    assert {tuple(p) for p in t.bonds.tolist()} == set(zip(i.tolist(), j.tolist()))


def test_open_mesh_is_an_error():
    box = trimesh.creation.box(extents=[0.01] * 3)
    box.update_faces(np.arange(len(box.faces) - 1))
    with pytest.raises(DemcalError, match="open"):
        fill_mesh(box, R)


def test_empty_mesh_is_an_error(tmp_path):
    with pytest.raises(DemcalError, match="empty"):
        fill_mesh(trimesh.Trimesh(), R)
    p = tmp_path / "empty.stl"
    p.write_text("solid empty\nendsolid empty\n")
    with pytest.raises(DemcalError):
        fill_mesh(p, R)


def test_too_small_mesh_is_an_error():
    tiny = trimesh.creation.box(extents=[0.1e-3] * 3)
    with pytest.raises(DemcalError, match="too small"):
        fill_mesh(tiny, 1e-3)


def test_mesh_unit_and_missing_file():
    with pytest.raises(DemcalError, match="no such"):
        fill_mesh("/nonexistent/leaf.stl", R)
    with pytest.raises(DemcalError, match="unit"):
        fill_mesh(builtin_mesh_path("single_bud"), R, mesh_unit="furlong")
    with pytest.raises(DemcalError, match="lattice"):
        fill_mesh(trimesh.creation.box(extents=[0.01] * 3), R, lattice="random")


def test_curved_thin_shell_gets_spheres_on_its_mid_surface():
    # a 0.2 mm shell of mean radius 20.1 mm, the top 60 deg of a tube along x (slopes up to 30 deg)
    tube = trimesh.creation.annulus(r_min=0.020, r_max=0.0202, height=0.02, sections=256)
    tube.apply_transform(trimesh.transformations.rotation_matrix(np.pi / 2, [0, 1, 0]))  # axis along x
    box = trimesh.creation.box(extents=[0.03, 2 * 0.0202 * np.sin(np.pi / 6), 0.01])
    box.apply_translation([0, 0, 0.0202 - 0.005 + 1e-4])
    shell = trimesh.boolean.intersection([tube, box], engine="manifold")
    assert shell.is_watertight
    t = fill_mesh(shell, R, align=False, recentre=False)  # in the tube's frame, to check the radius
    radial = np.hypot(t.centres[:, 1], t.centres[:, 2])
    assert np.all(np.abs(radial - 0.0201) < 5e-6)  # on the mid-surface, to the mesh's chord error
    assert t.n_bodies == 1  # neighbours along the slope still within the contact radius
    # count: one triangular-lattice column per 2 sqrt3 r^2 of the projected area (20 mm x box width)
    projected = 0.02 * 2 * 0.0202 * np.sin(np.pi / 6)
    assert abs(t.n_spheres / (projected / (2 * np.sqrt(3) * R**2)) - 1) < 0.03


@pytest.mark.parametrize("ext", ["obj", "ply"])
def test_obj_and_ply_fill_like_stl(tmp_path, ext):
    stl = builtin_mesh_path("single_bud")
    mesh = trimesh.load(stl, force="mesh")
    path = tmp_path / f"bud.{ext}"
    mesh.export(path)
    a = fill_mesh(stl, R, lattice_origin=lattice_origin(R))
    b = fill_mesh(path, R, lattice_origin=lattice_origin(R))
    assert a.n_spheres == b.n_spheres and a.n_bonds == b.n_bonds


def test_a_scan_in_any_pose_fills_like_the_flat_one():
    """Why fill_mesh aligns by default: a scanner leaves the leaf in any pose, and the column fill
    needs it flat in xy. Turned, the shipped two-leaf shoot fills to the flat count (within 1 %) and
    stays one bonded body; filled unaligned it loses a third of its spheres and falls apart."""
    mesh = load_mesh(builtin_mesh_path("one_bud_two_leaves"))
    flat = fill_mesh(mesh, R)
    assert flat.n_bodies == 1
    for degrees, axis in ((50, [1, 1, 0]), (90, [1, 0, 0]), (130, [1, -2, 3])):
        turned = mesh.copy()
        turned.apply_transform(trimesh.transformations.rotation_matrix(np.radians(degrees), axis))
        aligned = fill_mesh(turned, R)
        assert abs(aligned.n_spheres / flat.n_spheres - 1) < 0.01 and aligned.n_bodies == 1
        assert np.ptp(aligned.centres[:, 2]) < 1e-9  # one layer on the mid-surface
        unaligned = fill_mesh(turned, R, align=False, drop_strays=False)
        assert unaligned.n_spheres < 0.7 * flat.n_spheres and unaligned.n_bodies > 10


def test_symmetric_bodies_are_not_turned_by_the_alignment():
    """Equal principal moments (ball, cube, disc): the mesh's own axes are principal and are kept, so
    an axis-aligned cube still fills to exactly (10 mm / 2r)^3 spheres."""
    ball = trimesh.creation.icosphere(subdivisions=5, radius=5e-3)
    disc = trimesh.creation.cylinder(radius=5e-3, height=0.3e-3, sections=128)
    for mesh in (ball, disc, trimesh.creation.box(extents=[0.01] * 3)):
        assert np.allclose(principal_axes(mesh.moment_inertia), np.eye(3), atol=1e-9)
    assert fill_mesh(trimesh.creation.box(extents=[0.01] * 3), R, lattice="square").n_spheres == 8000
    # a general body: the rotation found undoes the pose (up to the axes' signs)
    pose = trimesh.transformations.rotation_matrix(0.7, [1, 2, 3])[:3, :3]
    found = principal_axes(pose @ np.diag([1.0, 2.0, 3.0]) @ pose.T)
    assert np.allclose(np.abs(found @ pose), np.eye(3), atol=1e-9) and np.linalg.det(found) > 0


def _sheet_with_islet(islet_mm: float, gap_mm: float = 3.0) -> trimesh.Trimesh:
    """A 10 x 10 mm sheet 0.2 mm thick and, `gap_mm` beyond its edge, a separate square islet."""
    sheet = trimesh.creation.box(extents=[0.01, 0.01, 0.0002])
    islet = trimesh.creation.box(extents=[islet_mm * 1e-3, islet_mm * 1e-3, 0.0002])
    islet.apply_translation([0.005 + (gap_mm + islet_mm / 2) * 1e-3, 0.0, 0.0])
    return trimesh.util.concatenate([sheet, islet])


def test_a_stray_fragment_is_dropped_with_a_warning():
    # an islet of ~1 sphere (< 1 % of ~460), 3 mm from the sheet: unbonded, it would be a free grain
    with pytest.warns(DemcalWarning, match=r"dropped \d+ stray sphere"):
        t = fill_mesh(_sheet_with_islet(0.6), R, align=False)
    assert t.n_bodies == 1
    alone = fill_mesh(trimesh.creation.box(extents=[0.01, 0.01, 0.0002]), R, align=False)
    assert t.n_spheres == alone.n_spheres and t.n_bonds == alone.n_bonds
    assert np.all(t.bonds < t.n_spheres)


def test_a_real_second_body_is_kept_and_strays_can_be_kept():
    big = fill_mesh(_sheet_with_islet(5.0), R, align=False)  # a quarter of the sheet: a second shell
    assert big.n_bodies == 2
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        kept = fill_mesh(_sheet_with_islet(0.6), R, align=False, drop_strays=False)
    assert kept.n_bodies == 2


def test_shipped_one_bud_one_leaf_aligned_is_one_body():
    # its aligned lattice puts one sphere alone in a serration of the margin (0.5 mm spacing)
    with pytest.warns(DemcalWarning, match="stray"):
        t = fill_mesh(builtin_mesh_path("one_bud_one_leaf"), R)
    assert t.n_bodies == 1


def _two_shells(second_extents_mm, invert_second):
    first = trimesh.creation.box(extents=[0.01, 0.008, 0.001])
    second = trimesh.creation.box(extents=np.asarray(second_extents_mm) * 1e-3)
    second.apply_translation([0.0, 0.015, 0.0])
    if invert_second:
        second.invert()
    return trimesh.util.concatenate([first, second])


@pytest.mark.parametrize("second_mm", [(10.0, 8.0, 1.0), (6.0, 5.0, 1.0)])
def test_a_shell_with_inverted_normals_is_filled_like_an_outward_one(second_mm):
    # a scan of two shells exported with mixed normals: the inverted one is still solid material.
    # Equal shells summed to ~0 volume (the alignment divided by it: "mesh is open (0 boundary edges)");
    # unequal ones turned the pair on edge and skipped the inverted shell.
    good = fill_mesh(_two_shells(second_mm, False), R)
    mixed = fill_mesh(_two_shells(second_mm, True), R)
    alone = [fill_mesh(trimesh.creation.box(extents=[0.01, 0.008, 0.001]), R),
             fill_mesh(trimesh.creation.box(extents=np.asarray(second_mm) * 1e-3), R)]
    assert mixed.n_spheres == good.n_spheres
    assert abs(mixed.n_spheres / (alone[0].n_spheres + alone[1].n_spheres) - 1) < 0.05  # lattice offsets differ
    assert mixed.n_bodies == 2
    assert mixed.bounding_size[2] <= 0.001 + 1e-12  # still flat: thinnest axis is the 1 mm thickness


def test_a_cavity_stays_a_cavity_when_the_whole_mesh_is_inverted():
    outer = trimesh.creation.box(extents=[0.01, 0.008, 0.002])
    cavity = trimesh.creation.box(extents=[0.006, 0.004, 0.001])
    cavity.invert()  # faces inwards: a hollow
    hollow = trimesh.util.concatenate([outer, cavity])
    inverted = hollow.copy()
    inverted.invert()
    solid = fill_mesh(outer, R, align=False, recentre=False)
    t = fill_mesh(hollow, R, align=False, recentre=False)
    t_inv = fill_mesh(inverted, R, align=False, recentre=False)
    assert t_inv.n_spheres == t.n_spheres < solid.n_spheres
    # no centre inside the cavity (|x| < 3, |y| < 2, |z| < 0.5 mm)
    inside = np.all(np.abs(t_inv.centres) < [0.003, 0.002, 0.0005], axis=1)
    assert not np.any(inside)


def test_a_fill_of_tens_of_millions_of_spheres_is_refused_before_it_starts():
    # 10 mm cube at r = 0.01 mm: 1.7e8 spheres in only 2.6e5 lattice columns (the columns bound passes);
    # the fill used to run on until the memory ran out (a 30 x 12 x 1 mm slab: > 13 GB in 5 min)
    cube = trimesh.creation.box(extents=[0.01] * 3)
    with pytest.raises(DemcalError, match=r"sphere_radius: .*about 1\.77e\+08 spheres"):
        fill_mesh(cube, 0.01e-3)


def test_the_sphere_bound_counts_the_lattice_spheres(monkeypatch):
    # the estimate is volume / lattice cell: a 10 mm cube at r = 0.25 mm holds 8000 cubic-lattice spheres
    import demcal.particles.fill as fill_module

    cube = trimesh.creation.box(extents=[0.01] * 3)
    monkeypatch.setattr(fill_module, "MAX_FILL_SPHERES", 7999)
    with pytest.raises(DemcalError, match=r"about 8e\+03 spheres \(at most 8e\+03\)"):
        fill_mesh(cube, R, lattice="square")
    monkeypatch.setattr(fill_module, "MAX_FILL_SPHERES", 8000)
    assert fill_mesh(cube, R, lattice="square").n_spheres == 8000


def test_a_scan_read_in_the_wrong_unit_is_named_with_the_unit_that_fits(tmp_path):
    # a 30 x 12 x 1 mm leaf saved in cm and read as mm is 3 mm long: it filled silently as ~19 spheres
    leaf = trimesh.creation.box(extents=[3.0, 1.2, 0.1])  # cm
    leaf.export(tmp_path / "leaf_cm.stl")
    with pytest.warns(DemcalWarning, match=r"3 x 1\.2 x 0\.1 mm.*pass --mesh-unit cm \(30 x 12 x 1 mm\)"):
        fill_mesh(tmp_path / "leaf_cm.stl", R)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        t = fill_mesh(tmp_path / "leaf_cm.stl", R, mesh_unit="cm")
    assert np.allclose(t.bounding_size[:2], [0.030, 0.012], atol=2 * R)
    leaf.apply_scale(10.0)  # mm, read as cm: 300 mm long
    leaf.export(tmp_path / "leaf_mm.stl")
    with pytest.warns(DemcalWarning, match=r"300 x 120 x 10 mm.*pass --mesh-unit mm"):
        fill_mesh(tmp_path / "leaf_mm.stl", 1e-3, mesh_unit="cm")
