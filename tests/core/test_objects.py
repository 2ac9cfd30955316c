"""Object models: analytic and grid SDFs, samples, visibility, mesh loading, catalogue."""

import pickle
from pathlib import Path

import numpy as np
import open3d as o3d
import pytest
import trimesh

from manipgraph import objects, se3
from manipgraph.errors import MeasurementError, ModelError
from manipgraph.objects import (
    Box,
    Capsule,
    Cylinder,
    MeshModel,
    Sphere,
    Symmetry,
    Tube,
    Union,
    axis_angle,
    catalogue,
    get,
    names,
)
from manipgraph.units import mm


# ------------------------------------------------------------- closed forms
def box_reference(p, size):
    h = np.asarray(size) / 2.0
    outside = np.linalg.norm(p - np.clip(p, -h, h), axis=1)
    inside = -np.min(h - np.abs(p), axis=1)
    return np.where(np.all(np.abs(p) <= h, axis=1), inside, outside)


def profile_reference(rho, z, r_in, r_out, hh):
    """Exact SDF of a solid of revolution whose (ρ, z) profile is [r_in, r_out] × [−hh, hh]."""
    q = np.stack([rho, z], axis=1)
    lo, hi = np.array([r_in, -hh]), np.array([r_out, hh])
    outside = np.linalg.norm(q - np.clip(q, lo, hi), axis=1)
    walls = [rho - r_in] if r_in > 0 else []
    inside = -np.min(np.stack(walls + [r_out - rho, hh - np.abs(z)], axis=1), axis=1)
    is_in = (rho >= r_in) & (rho <= r_out) & (np.abs(z) <= hh)
    return np.where(is_in, inside, outside)


def capsule_reference(p, radius, length):
    seg = np.zeros_like(p)
    seg[:, 2] = np.clip(p[:, 2], -length / 2, length / 2)
    return np.linalg.norm(p - seg, axis=1) - radius


PRIMITIVES = {
    "box": (Box(mm([57.0, 40.0, 25.0])), lambda p: box_reference(p, mm([57.0, 40.0, 25.0]))),
    "cylinder": (Cylinder(mm(30.0), mm(100.0)),
                 lambda p: profile_reference(np.hypot(p[:, 0], p[:, 1]), p[:, 2], 0.0, mm(30.0), mm(50.0))),
    "tube": (Tube(mm(36.0), mm(40.0), mm(100.0)),
             lambda p: profile_reference(np.hypot(p[:, 0], p[:, 1]), p[:, 2], mm(36.0), mm(40.0), mm(50.0))),
    "sphere": (Sphere(mm(20.0)), lambda p: np.linalg.norm(p, axis=1) - mm(20.0)),
    "capsule": (Capsule(mm(8.0), mm(60.0)), lambda p: capsule_reference(p, mm(8.0), mm(60.0))),
}


def query_points(model, rng, n=3000):
    """Uniform points around the object plus points within 1 mm of surface samples (edges included)."""
    lo, hi = model.bounds
    pad = 0.3 * (hi - lo)
    uniform = rng.uniform(lo - pad, hi + pad, (n, 3))
    surface, _ = model.surface_samples(n, seed=7)
    near = surface + rng.normal(0.0, mm(1.0), surface.shape)
    corners = np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)])
    edges = lo + corners * (hi - lo)
    near_edges = np.repeat(edges, 50, axis=0) + rng.normal(0.0, mm(2.0), (400, 3))
    return np.concatenate([uniform, near, near_edges])


@pytest.mark.parametrize("kind", PRIMITIVES)
def test_primitive_sdf_matches_closed_form(kind, rng):
    model, reference = PRIMITIVES[kind]
    p = query_points(model, rng)
    d, g = model.sdf_and_gradient(p)
    d_ref = reference(p)
    assert np.any(d_ref < 0) and np.any(d_ref > 0)
    np.testing.assert_array_equal(np.sign(d), np.sign(d_ref))
    np.testing.assert_allclose(d, d_ref, atol=1e-12)
    np.testing.assert_allclose(model.sdf(p), d, atol=0)
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-12)


@pytest.mark.parametrize("kind", PRIMITIVES)
def test_primitive_gradient_matches_central_differences(kind, rng):
    model, _ = PRIMITIVES[kind]
    p = query_points(model, rng, n=500)
    _, g = model.sdf_and_gradient(p)
    eps = 1e-7
    g_num = np.stack([(model.sdf(p + eps * e) - model.sdf(p - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(g, g_num, atol=1e-6)


def test_box_outside_gradient_points_away_from_the_nearest_box_point(rng):
    size = mm([57.0, 40.0, 25.0])
    box = Box(size)
    p = rng.uniform(-0.1, 0.1, (2000, 3))
    outside = box_reference(p, size) > 0
    q = np.clip(p, -size / 2, size / 2)
    _, g = box.sdf_and_gradient(p[outside])
    expected = (p - q)[outside] / np.linalg.norm((p - q)[outside], axis=1, keepdims=True)
    np.testing.assert_allclose(g, expected, atol=1e-12)


def test_union_is_min_of_parts_and_closest_point_lies_on_surface(rng):
    cube, bar = Box(mm(40.0)), Box(mm([90.0, 15.0, 15.0]))
    model = Union([(cube, se3.pose(t=[-0.06, 0, 0])), (cube, se3.pose(t=[0.06, 0, 0])), (bar, se3.pose())])
    p = query_points(model, rng, n=1000)
    parts = np.stack([box_reference(p - [-0.06, 0, 0], mm([40.0] * 3)), box_reference(p - [0.06, 0, 0], mm([40.0] * 3)),
                      box_reference(p, mm([90.0, 15.0, 15.0]))])
    np.testing.assert_allclose(model.sdf(p), parts.min(axis=0), atol=1e-12)
    outside = model.sdf(p) > 0
    np.testing.assert_allclose(model.sdf(model.closest_surface_point(p[outside])), 0.0, atol=1e-12)


def test_rotated_union_part_transforms_value_and_gradient(rng):
    R = axis_angle([1.0, 1.0, 0.0], 0.7)
    T = se3.pose(R, [0.01, -0.02, 0.03])
    cyl = Cylinder(mm(20.0), mm(50.0))
    model = Union([(cyl, T)])
    p = rng.uniform(-0.08, 0.08, (500, 3))
    d, g = model.sdf_and_gradient(p)
    d_part, g_part = cyl.sdf_and_gradient(se3.inverse_transform_points(T, p))
    np.testing.assert_allclose(d, d_part, atol=1e-15)
    np.testing.assert_allclose(g, g_part @ R.T, atol=1e-12)


@pytest.mark.parametrize("name", ["rubiks_cube", "tomato_soup_can", "cup", "test_tube", "two_cubes_handle"])
def test_analytic_surface_samples_lie_on_surface_with_gradient_normals(name):
    model = get(name)
    p, n = model.surface_samples(3000, seed=3)
    d, g = model.sdf_and_gradient(p)
    assert p.shape == n.shape == (3000, 3)
    assert np.max(np.abs(d)) < 1e-6
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-12)
    np.testing.assert_allclose(n, g, atol=1e-9)


def test_surface_samples_deterministic_per_seed_and_default_set_cached():
    model = Cylinder(mm(30.0), mm(100.0))
    a, _ = model.surface_samples(500, seed=11)
    b, _ = model.surface_samples(500, seed=11)
    c, _ = model.surface_samples(500, seed=12)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    d1, _ = model.surface_samples()
    d1[:] = 0.0  # callers get a copy: the cached default set is untouched
    d2, _ = model.surface_samples()
    assert np.all(np.abs(model.sdf(d2)) < 1e-12)


def test_union_samples_are_area_uniform_over_exposed_surface():
    # two cubes of 40 mm and a bar: exposed areas are known in closed form
    model = get("two_cubes_handle")
    p, _ = model.surface_samples(40000, seed=5)
    cube_face, bar_end = mm(40.0) ** 2, mm(15.0) ** 2
    cube_area = 6 * cube_face - bar_end
    bar_area = 4 * mm(15.0) * mm(80.0)
    on_bar = np.abs(p[:, 0]) < mm(40.0) - 1e-9
    assert on_bar.mean() == pytest.approx(bar_area / (bar_area + 2 * cube_area), abs=0.01)


# --------------------------------------------------------------- visibility
def test_cube_seen_from_plus_x_shows_only_plus_x_face():
    cube = get("rubiks_cube")
    p, n = cube.surface_samples(2000, seed=1)
    mask = cube.visible(np.array([0.5, 0.0, 0.0]), p, n)
    np.testing.assert_array_equal(mask, np.isclose(n[:, 0], 1.0))
    assert mask.sum() > 200


def test_self_occluded_points_are_hidden():
    model = get("two_cubes_handle")
    p, n = model.surface_samples(4000, seed=2)
    camera = np.array([0.5, 0.0, 0.0])
    facing = np.einsum("ij,ij->i", n, camera - p) > 0
    mask = model.visible(camera, p, n)
    far_face = np.isclose(n[:, 0], 1.0) & np.isclose(p[:, 0], mm(-40.0))
    near_face = np.isclose(n[:, 0], 1.0) & np.isclose(p[:, 0], mm(80.0))
    assert far_face.sum() > 50 and np.all(facing[far_face])
    assert not mask[far_face].any()
    assert mask[near_face].all()
    np.testing.assert_array_equal(mask, near_face)


# ------------------------------------------------------------------- meshes
def band_points(model, rng, n):
    lo, hi = model.bounds
    return rng.uniform(lo - 0.02, hi + 0.02, (n, 3))


@pytest.fixture(scope="module")
def torus():
    mesh = trimesh.creation.torus(major_radius=25.0, minor_radius=8.0, major_sections=96, minor_sections=48)
    return objects.from_mesh(mesh, units="mm", name="torus")


def test_mesh_grid_sdf_error_in_band_against_raycasting_scene(torus, rng):
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(torus.mesh.vertices.astype(np.float32)),
                        o3d.core.Tensor(torus.mesh.faces.astype(np.uint32)))
    p = band_points(torus, rng, 60_000)
    reference = scene.compute_signed_distance(o3d.core.Tensor(p.astype(np.float32)), nsamples=5).numpy()
    band = np.abs(reference) < 0.02
    assert band.mean() > 0.5 and np.any(reference[band] < -mm(5.0))
    err = np.abs(torus.sdf(p) - reference)[band]
    assert err.max() <= mm(0.5)
    assert torus.grid_build_seconds is not None


def test_mesh_grid_gradient_is_derivative_of_interpolant(torus, rng):
    p = band_points(torus, rng, 400)
    p = np.concatenate([p, torus.bounds[1] + rng.uniform(0.03, 0.1, (100, 3))])  # beyond the grid box
    _, g = torus.sdf_and_gradient(p)
    eps = 1e-7
    g_num = np.stack([(torus.sdf(p + eps * e) - torus.sdf(p - eps * e)) / (2 * eps) for e in np.eye(3)], axis=1)
    np.testing.assert_allclose(g, g_num, atol=1e-3)
    near = np.abs(torus.sdf(p)) < 0.02
    np.testing.assert_allclose(np.linalg.norm(g[near], axis=1), 1.0, atol=0.05)


def test_mesh_grid_beyond_box_is_an_upper_bound_close_to_exact(torus, rng):
    p = torus.bounds[1] + rng.uniform(0.03, 0.1, (200, 3))
    d, exact = torus.sdf(p), torus.exact_sdf(p)
    assert np.all(d >= exact - mm(0.5))
    assert np.all(d <= exact + 0.1 * exact)


def test_mesh_samples_lie_on_mesh_with_outward_normals(torus):
    p, n = torus.surface_samples(2000, seed=4)
    assert np.max(np.abs(torus.exact_sdf(p))) < 1e-6
    outside = torus.exact_sdf(p + mm(0.5) * n)
    inside = torus.exact_sdf(p - mm(0.5) * n)
    assert np.all(outside > 0) and np.all(inside < 0)


def test_mesh_in_millimetres_passed_as_metres_is_refused():
    mesh = trimesh.creation.box(extents=[57.0, 57.0, 57.0])
    with pytest.raises(ModelError, match="units='mm'"):
        objects.from_mesh(mesh, units="m")
    np.testing.assert_allclose(objects.from_mesh(mesh, units="mm").extent, mm([57.0] * 3))
    with pytest.raises(ModelError, match="units="):
        objects.from_mesh(trimesh.creation.box(extents=[0.057] * 3), units="mm")
    with pytest.raises(ModelError, match="units must be one of"):
        objects.from_mesh(mesh, units="inch")


def test_non_watertight_mesh_refused_without_repair_and_closed_with_repair():
    box = trimesh.creation.box(extents=[40.0, 30.0, 20.0])
    holed = trimesh.Trimesh(box.vertices, box.faces[1:], process=False)
    assert not holed.is_watertight
    with pytest.raises(ModelError, match="not watertight.*repair=True"):
        objects.from_mesh(holed, units="mm")
    model = objects.from_mesh(holed, units="mm", repair=True)
    assert model.mesh.is_watertight
    assert model.exact_sdf(np.zeros((1, 3)))[0] == pytest.approx(-mm(10.0), abs=1e-7)


def test_mug_handle_is_capped_and_treated_as_union_of_bodies():
    mug = get("mug")
    assert isinstance(mug, MeshModel) and mug.mesh.is_watertight and mug.n_bodies == 2
    p, n = mug.surface_samples(3000, seed=1)
    assert np.max(np.abs(mug.exact_sdf(p))) < 1e-6
    assert np.all(mug.exact_sdf(p + mm(0.3) * n) > 0)  # no sample buried in the other body
    handle = np.array([[0.0, 0.077, 0.05]])  # inside the grip of the handle, far from the body
    assert mug.exact_sdf(handle)[0] < 0


def test_missing_mesh_file_is_a_model_error(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        objects.from_mesh(tmp_path / "nope.obj", units="m")


# --------------------------------------------------------- input validation
@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((4, 2)), np.zeros((2, 3, 1))])
def test_query_with_wrong_shape_names_the_argument(bad):
    with pytest.raises(MeasurementError, match=r"p_O must be an \(N, 3\) array.*got shape"):
        get("rubiks_cube").sdf(bad)


def test_query_with_nan_names_the_argument_and_rows():
    p = np.zeros((5, 3))
    p[3, 1] = np.nan
    with pytest.raises(MeasurementError, match=r"p_O has 1 row\(s\) with NaN.*\[3\]"):
        get("tomato_soup_can").sdf_and_gradient(p)


def test_visible_validates_each_argument():
    cube = get("rubiks_cube")
    p, n = cube.surface_samples(10, seed=0)
    with pytest.raises(MeasurementError, match="camera_p_O"):
        cube.visible(np.zeros((1, 3)), p, n)
    with pytest.raises(MeasurementError, match="normals must match"):
        cube.visible(np.ones(3), p, n[:5])
    with pytest.raises(MeasurementError, match="points"):
        cube.visible(np.ones(3), p.ravel(), n)


def test_primitive_with_non_si_dimension_is_refused():
    with pytest.raises(ModelError, match="metres"):
        Box(57.0)
    with pytest.raises(ModelError, match="radius: must be a finite number > 0"):
        Cylinder(-0.01, 0.1)
    with pytest.raises(ModelError, match=r"size: magnitude 5.7e-05 m is below .*converted again"):
        Box(mm(0.057))


# ---------------------------------------------------------------- catalogue
EXPECTED_EXTENT_MM = {
    "rubiks_cube": [57, 57, 57], "calibration_cube": [25, 25, 25], "tomato_soup_can": [60, 60, 100],
    "cup": [104, 80, 100], "test_tube": [16, 16, 98], "vial": [22, 22, 50], "beaker": [60, 60, 80],
    "glass": [52, 52, 90], "flask": [60, 60, 105], "two_cubes_handle": [160, 40, 40],
    "crystal_tube": [18, 18, 107.5], "plastic_bolt": [17, 17, 56], "bearing_shaft": [12, 12, 91],
    "metal_fixture": [71, 30, 6],
    "mug": [82, 121.6, 100], "duck": [82.7, 77.0, 57.6], "bunny": [92.6, 144.3, 197.5],
    # the pre-touch thesis's household objects (manipgraph.objects.household)
    "air_freshener": [66, 66, 183], "clock": [220, 220, 46], "cleanser": [114.5, 60, 222],
    "controller": [193.6, 91.3, 46], "fruit_bowl": [224, 224, 78], "gripper": [128, 90, 45],
    "toy": [103.6, 44, 100], "wallet": [110, 90, 21], "metal_bowl": [180, 180, 60], "banana": [205.2, 78.9, 36],
    "lemon": [96, 56, 56], "coffee_can": [100, 100, 140], "hammer": [304.3, 131.6, 30],
    "bell_pepper": [120, 120, 95.5], "soda_bottle": [240, 66, 66],
}


def test_catalogue_entries_build_with_plausible_extents():
    rows = catalogue()
    assert [r[0] for r in rows] == names() == list(EXPECTED_EXTENT_MM)
    for name, extent, symmetry in rows:
        np.testing.assert_allclose(extent, mm(EXPECTED_EXTENT_MM[name]), atol=mm(0.5), err_msg=name)
        assert isinstance(symmetry, str) and symmetry
        model = get(name)
        assert model is get(name) and model.name == name and model.mesh.is_watertight


def test_unknown_object_lists_the_catalogue():
    with pytest.raises(ModelError, match="rubiks_cube"):
        get("teapot")


def test_models_pickle_after_ray_casting():
    cube = get("rubiks_cube")
    p, n = cube.surface_samples(20, seed=0)
    cube.visible(np.ones(3), p, n)
    clone = pickle.loads(pickle.dumps(cube))
    np.testing.assert_array_equal(clone.visible(np.ones(3), p, n), cube.visible(np.ones(3), p, n))


# ----------------------------------------------------------------- symmetry
def test_cube_group_has_24_distinct_proper_rotations():
    R = Symmetry.cube().rotations
    assert R.shape == (24, 3, 3)
    np.testing.assert_allclose(np.linalg.det(R), 1.0)
    flat = np.round(R.reshape(24, 9), 9)
    assert len(np.unique(flat, axis=0)) == 24
    assert np.allclose(np.abs(R).sum(axis=2), 1.0)  # signed permutations


def test_cylinder_symmetry_representatives_and_group_checks():
    sym = Symmetry.cylinder((0, 0, 1), flip=True)
    reps = sym.representatives(360)
    assert reps.shape == (720, 3, 3)
    z = reps @ np.array([0.0, 0.0, 1.0])
    np.testing.assert_allclose(np.abs(z[:, 2]), 1.0, atol=1e-12)
    assert np.sum(z[:, 2] < 0) == 360
    assert len(Symmetry.cylinder(flip=False).representatives(10)) == 10
    with pytest.raises(ModelError, match="identity"):
        Symmetry(axis_angle([0, 0, 1], 0.3)[None])
    with pytest.raises(ModelError, match="proper rotations"):
        Symmetry(np.stack([np.eye(3), np.diag([1.0, 1.0, -1.0])]))


def test_unchecked_grid_query_of_a_nan_point_is_nan_not_a_crash(torus):
    """The factors query without validation; a NaN point (from a NaN pose) must not become a grid index."""
    p = np.array([[np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [0.025, 0.0, 0.0]])
    d, g = torus.sdf_and_gradient_unchecked(p)
    assert np.isnan(d[:2]).all() and np.isnan(g[:2]).all()
    assert abs(d[2] + mm(8.0)) < mm(0.5)  # on the torus' core circle: the minor radius inside


# ------------------------------------------------------------ user objects
def _random_urdf(index: int) -> Path:
    import pybullet_data

    return Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.urdf"


def test_per_axis_scale_stretches_each_axis():
    box = trimesh.creation.box(extents=[10.0, 10.0, 10.0])
    model = objects.from_mesh(box, units="mm", scale=[2.0, 3.0, 4.0])
    np.testing.assert_allclose(model.extent, mm([20.0, 30.0, 40.0]))
    for bad in ([1.0, 2.0], [1.0, -1.0, 1.0], [1.0, np.nan, 1.0], 0.0):
        with pytest.raises(ModelError, match="scale must be"):
            objects.from_mesh(box, units="mm", scale=bad)


def test_zero_volume_meshes_are_refused():
    flat = trimesh.creation.box(extents=[40.0, 30.0, 0.0])
    coplanar = trimesh.Trimesh(np.array([[0, 0, 0], [40, 0, 40], [0, 30, 0], [10, 10, 10.0]]),
                               np.array([[0, 1, 2], [0, 3, 1], [1, 3, 2], [0, 2, 3]]))
    assert coplanar.is_watertight  # closed, yet flat: only the volume test catches it
    for mesh in (flat, coplanar):
        with pytest.raises(ModelError, match="watertight|volume"):
            objects.from_mesh(mesh, units="mm")


def test_from_urdf_applies_the_mesh_scale_and_matches_from_mesh():
    urdf = _random_urdf(7)
    model = objects.from_urdf(urdf)
    direct = objects.from_mesh(urdf.with_suffix(".obj"), units="m", scale=[0.015] * 3)
    np.testing.assert_allclose(model.bounds, direct.bounds, atol=1e-12)
    assert model.name == "random_obj_007"
    assert 0.02 < float(np.max(model.extent)) < 0.2  # the file's units × 0.015: a hand-sized shape


def test_from_urdf_applies_origin_and_per_axis_scale(tmp_path):
    box = trimesh.creation.box(extents=[1.0, 1.0, 1.0])
    box.export(tmp_path / "unit.obj")
    (tmp_path / "o.urdf").write_text(
        '<robot name="r"><link name="thing"><collision><origin xyz="0.1 0 0" rpy="0 0 1.5707963267948966"/>'
        '<geometry><mesh filename="unit.obj" scale="0.02 0.04 0.06"/></geometry></collision></link></robot>')
    model = objects.from_urdf(tmp_path / "o.urdf")
    # scaled to 20 × 40 × 60 mm, then turned 90° about z: x and y extents swap; centre moved to x = 0.1 m
    np.testing.assert_allclose(model.extent, [0.04, 0.02, 0.06], atol=1e-9)
    np.testing.assert_allclose(model.bounds.mean(axis=0), [0.1, 0.0, 0.0], atol=1e-9)


def test_from_urdf_bad_files_are_model_errors(tmp_path):
    with pytest.raises(ModelError, match="does not exist"):
        objects.from_urdf(tmp_path / "none.urdf")
    (tmp_path / "two.urdf").write_text(
        '<robot name="r"><link name="a"><visual><geometry><box size="1 1 1"/></geometry></visual></link>'
        '<link name="b"><visual><geometry><box size="1 1 1"/></geometry></visual></link></robot>')
    with pytest.raises(ModelError, match="2 link"):
        objects.from_urdf(tmp_path / "two.urdf", geometry="visual")
    (tmp_path / "box.urdf").write_text(
        '<robot name="r"><link name="a"><collision><geometry><box size="1 1 1"/></geometry></collision></link></robot>')
    with pytest.raises(ModelError, match="no <collision><geometry><mesh>"):
        objects.from_urdf(tmp_path / "box.urdf")
    (tmp_path / "missing.urdf").write_text(
        '<robot name="r"><link name="a"><collision><geometry><mesh filename="gone.obj"/></geometry></collision>'
        '</link></robot>')
    with pytest.raises(ModelError, match="not found"):
        objects.from_urdf(tmp_path / "missing.urdf")


def test_sdf_grid_second_load_reads_the_disk_cache_and_equals_the_first(tmp_path, monkeypatch):
    monkeypatch.setenv("MANIPGRAPH_SDF_CACHE", str(tmp_path / "cache"))
    urdf = _random_urdf(3)
    first = objects.from_urdf(urdf, resolution=2e-3)
    grid = first.grid
    assert first.grid_source == "built" and first.grid_cache_path.is_file()
    second = objects.from_urdf(urdf, resolution=2e-3)
    again = second.grid
    assert second.grid_source == "cache" and second.grid_build_seconds is None
    np.testing.assert_array_equal(again.values, grid.values)
    np.testing.assert_array_equal(again.origin, grid.origin)
    assert again.spacing == grid.spacing
    other = objects.from_urdf(urdf, resolution=3e-3)  # another resolution: another key
    assert other.grid_cache_path != first.grid_cache_path
    stretched = objects.from_mesh(urdf.with_suffix(".obj"), units="m", scale=[0.015, 0.015, 0.016], resolution=2e-3)
    assert stretched.grid_cache_path != first.grid_cache_path  # other geometry: another key
    monkeypatch.setenv("MANIPGRAPH_SDF_CACHE", "off")
    assert objects.from_urdf(urdf, resolution=2e-3).grid_cache_path is None
