"""Sensor models: calibration curve, ToF beams, tactile depth ↔ points, silhouettes and mask noise."""

import gtsam
import numpy as np
import pytest

import manipgraph.objects as objects
from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.camera import depth_to_points, pixel_rays
from manipgraph.frontends.proximity_model import ProximityCalibration, beam_points
from manipgraph.frontends.silhouette import boundary, mask_to_rays
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.records import SilhouetteMask, TactileDepthImage
from manipgraph.sim.camera import render_depth, render_silhouette
from manipgraph.sim.masks import corrupt_mask
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.tactile import render_tactile_depth
from manipgraph.sim.tof import TofSensor
from manipgraph.units import cm
from tests.frontends.pads import PAD_MAX_DEPTH, PAD_PITCH, PAD_SHAPE, can_pad_pose

K = np.array([[500.0, 0.0, 80.0], [0.0, 500.0, 60.0], [0.0, 0.0, 1.0]])


# ------------------------------------------------------------------ calibration curve (eq. 3.1)
TRUE_CURVE = ProximityCalibration(a=900.0, b=np.exp(-60.0), c=120.0)  # decays by e every 1.7 cm


@pytest.mark.parametrize("fix_c", [False, True])
def test_calibration_fit_recovers_the_curve(rng, fix_c):
    x = np.linspace(cm(0.2), cm(5.0), 25)
    y = TRUE_CURVE.reading(x) + rng.normal(0.0, 2.0, x.size)
    fit = ProximityCalibration.fit(x, y, c=TRUE_CURVE.c if fix_c else None)
    assert fit.a == pytest.approx(TRUE_CURVE.a, rel=0.02)
    assert np.log(fit.b) == pytest.approx(np.log(TRUE_CURVE.b), rel=0.02)
    assert fit.c == pytest.approx(TRUE_CURVE.c, abs=3.0)


def test_inverse_round_trips():
    x = np.linspace(cm(0.1), cm(6.0), 40)
    assert np.allclose(TRUE_CURVE.distance(TRUE_CURVE.reading(x)), x, atol=1e-12)
    # eq. (3.1) written as in the thesis
    y = TRUE_CURVE.reading(x)
    thesis = (np.log(y - TRUE_CURVE.c) - np.log(TRUE_CURVE.a)) / np.log(TRUE_CURVE.b)
    assert np.allclose(TRUE_CURVE.distance(y), thesis)


def test_range_sigma_is_reading_noise_over_slope():
    x, h = cm(2.0), 1e-7
    slope = (TRUE_CURVE.reading(x + h) - TRUE_CURVE.reading(x - h)) / (2 * h)
    assert TRUE_CURVE.range_sigma(x, 2.0) == pytest.approx(2.0 / abs(slope), rel=1e-6)


def test_calibration_refusals():
    with pytest.raises(MeasurementError, match="no-object value"):
        TRUE_CURVE.distance([TRUE_CURVE.c - 1.0])
    with pytest.raises(MeasurementError, match="centimetres"):
        ProximityCalibration.fit([1.0, 2.0, 3.0, 4.0, 5.0], [900.0, 500.0, 300.0, 200.0, 150.0])
    with pytest.raises(MeasurementError, match="distinct distances"):
        ProximityCalibration.fit([0.01, 0.01, 0.02], [500.0, 500.0, 300.0])
    with pytest.raises(MeasurementError, match="b must be"):
        ProximityCalibration(a=1.0, b=1.0, c=0.0)


def test_calibrated_readings_become_beams_with_no_return_below_the_noise_floor():
    x = np.array([cm(1.0), cm(3.0), cm(20.0)])
    y = TRUE_CURVE.reading(x)
    beams = TRUE_CURVE.beams(y, np.zeros((3, 3)), np.tile([0.0, 0.0, 1.0], (3, 1)), sigma=1e-3,
                             max_range=cm(5.0), noise_floor=5.0)
    assert beams.returned.tolist() == [True, True, False]
    assert np.allclose(beams.range[:2], x[:2]) and beams.range[2] == cm(5.0)
    assert np.allclose(beam_points(beams), [[0, 0, cm(1.0)], [0, 0, cm(3.0)]])


# ------------------------------------------------------------------------------- ToF beams
@pytest.fixture(scope="module")
def cube_at_5cm():
    cube = objects.get("rubiks_cube")
    return Raycaster(cube), se3.pose(t=[0.0, 0.0, 0.05 + 0.0285])  # face 5 cm in front of the sensor


def test_tof_ranges_have_millimetre_noise(cube_at_5cm):
    raycaster, S_T_O = cube_at_5cm
    n = 400
    dirs = np.tile([0.0, 0.0, 1.0], (n, 1))
    origins = np.column_stack([np.linspace(-0.02, 0.02, n), np.zeros(n), np.zeros(n)])
    beams = TofSensor().simulate(raycaster, S_T_O, origins, dirs, np.random.default_rng(0))
    assert beams.returned.all() and beams.sigma == 1e-3
    err = beams.range - 0.05
    assert abs(err.mean()) < 3e-4 and np.std(err) == pytest.approx(1e-3, rel=0.15)


def test_tof_return_depends_on_colour_and_misses_are_free_space(cube_at_5cm):
    raycaster, _ = cube_at_5cm
    far = se3.pose(t=[0.0, 0.0, 0.15 + 0.0285])  # 15 cm: beyond the 10 cm specification
    origins, dirs = np.array([[0.0, 0.0, 0.0], [0.2, 0.0, 0.0]]), np.tile([0.0, 0.0, 1.0], (2, 1))
    white = TofSensor().simulate(raycaster, far, origins, dirs, np.random.default_rng(1), colour="white")
    black = TofSensor().simulate(raycaster, far, origins, dirs, np.random.default_rng(1), colour="black")
    assert white.returned.tolist() == [True, False]  # the second beam misses the cube
    assert white.sigma == TofSensor().sigma_outside  # outside 1–10 cm
    assert not black.returned.any() and black.max_range == 0.10
    with pytest.raises(MeasurementError, match="colour"):
        TofSensor().simulate(raycaster, far, origins, dirs, np.random.default_rng(1), colour="red")


# -------------------------------------------------------------------------------- ray casting
def test_hits_are_refined_onto_the_exact_surface(can_raycaster, can):
    d_C = pixel_rays(K, (120, 160)).reshape(-1, 3)
    C_T_O = se3.pose(gtsam.Rot3.Rx(1.2).matrix(), [0.0, 0.0, 0.25])
    t, hit, n_C = can_raycaster.cast(C_T_O, np.zeros_like(d_C), d_C)
    p_O = se3.inverse_transform_points(C_T_O, t[hit, None] * d_C[hit])
    assert hit.sum() > 1000
    incidence = -np.einsum("ij,ij->i", n_C[hit], d_C[hit])
    assert np.all(incidence > -0.05)  # normals face the camera (up to facet-grazing rays at the rim)
    error = np.abs(can.sdf(p_O))
    assert np.max(error[incidence > 0.05]) < 1e-9  # the 96-section mesh alone is off by up to ~15 µm
    assert np.max(error) < 5e-5  # grazing rays keep the facet hit


def test_depth_round_trip_lands_on_the_model(can_raycaster, can):
    C_T_O = se3.pose(gtsam.Rot3.Ry(0.5).matrix(), [0.01, 0.0, 0.3])
    depth = render_depth(can_raycaster, C_T_O, K, (120, 160))
    p_C = depth_to_points(depth, K, stride=2)
    assert p_C.shape[0] == np.count_nonzero(depth[::2, ::2])
    assert np.percentile(np.abs(can.sdf(se3.inverse_transform_points(C_T_O, p_C))), 99) < 1e-9
    with pytest.raises(MeasurementError, match="millimetres"):
        depth_to_points(depth * 1e3, K)
    with pytest.raises(MeasurementError, match="rng"):
        render_depth(can_raycaster, C_T_O, K, (12, 16), sigma=1e-3)


# ------------------------------------------------------------------------------------ tactile
def test_tactile_image_to_points_on_the_can(can_raycaster, can):
    S_T_O = can_pad_pose(phi=0.4, height=0.01, indent=1e-3, alpha=0.2)
    image = render_tactile_depth(can_raycaster, S_T_O, PAD_SHAPE, PAD_PITCH, PAD_MAX_DEPTH)
    assert image.depth.max() == pytest.approx(1e-3, abs=1e-9)  # the pressed depth
    full = depth_image_to_patch(image, sigma=3e-5)
    sparse = depth_image_to_patch(image, sigma=3e-5, stride=3)
    assert sparse.p_S.shape[0] == pytest.approx(full.p_S.shape[0] / 9, rel=0.1)
    assert np.max(np.abs(can.sdf(se3.inverse_transform_points(S_T_O, full.p_S)))) < 1e-9
    assert np.all(full.p_S[:, 2] <= 0.0)  # object surface below the undeformed gel


def test_tactile_saturation_no_contact_and_impossible_poses(can_raycaster):
    deep = render_tactile_depth(can_raycaster, can_pad_pose(0.0, 0.0, indent=2.2e-3), PAD_SHAPE, PAD_PITCH,
                                PAD_MAX_DEPTH)
    patch = depth_image_to_patch(deep, sigma=3e-5)
    assert np.count_nonzero(deep.depth == PAD_MAX_DEPTH) > 0
    assert patch.p_S[:, 2].min() > -PAD_MAX_DEPTH  # saturated pixels (depth unknown) dropped
    away = render_tactile_depth(can_raycaster, can_pad_pose(0.0, 0.0, indent=-1e-3), PAD_SHAPE, PAD_PITCH,
                                PAD_MAX_DEPTH)
    with pytest.raises(MeasurementError, match="touches nothing"):
        depth_image_to_patch(away, sigma=3e-5)
    with pytest.raises(MeasurementError, match="penetrates"):
        render_tactile_depth(can_raycaster, can_pad_pose(0.0, 0.0, indent=0.02), PAD_SHAPE, PAD_PITCH,
                             PAD_MAX_DEPTH)
    with pytest.raises(MeasurementError, match="millimetres"):
        TactileDepthImage(depth=np.zeros((4, 4)), pixel_pitch=0.1, max_depth=2.0)


# --------------------------------------------------------------------------------- silhouette
@pytest.fixture(scope="module")
def sphere_mask():
    sphere = objects.Sphere(0.02)
    return render_silhouette(Raycaster(sphere), se3.pose(t=[0.0, 0.0, 0.5]), K, (120, 160))


def test_silhouette_of_a_sphere_has_its_projected_area(sphere_mask):
    r_px = 500.0 * 0.02 / np.sqrt(0.5 ** 2 - 0.02 ** 2)
    assert sphere_mask.mask.sum() == pytest.approx(np.pi * r_px ** 2, rel=0.03)


def test_mask_to_rays_all_and_boundary(sphere_mask):
    rays = mask_to_rays(sphere_mask, sigma=1e-3)
    edge = mask_to_rays(sphere_mask, sigma=1e-3, pixels="boundary")
    assert rays.d_C.shape[0] == sphere_mask.mask.sum()
    assert edge.d_C.shape[0] == pytest.approx(2 * np.pi * 20.0, rel=0.35)
    angles = np.arccos(np.clip(edge.d_C[:, 2], -1, 1))  # all boundary rays graze the sphere's rim
    assert np.ptp(angles) < 2.5 * np.arctan(1.0 / 500.0)
    assert np.allclose(np.linalg.norm(rays.d_C, axis=1), 1.0)


def test_boundary_ignores_the_image_border():
    m = np.zeros((6, 6), dtype=bool)
    m[:, :3] = True  # touches the top, bottom and left borders
    assert boundary(m).sum() == 6 and boundary(m)[:, 2].all()


def test_mask_noise_grows_shrinks_and_jags(sphere_mask, rng):
    n = sphere_mask.mask.sum()
    grown = corrupt_mask(sphere_mask, rng, grow_px=2).mask
    shrunk = corrupt_mask(sphere_mask, rng, grow_px=-2).mask
    assert grown.sum() > n > shrunk.sum()
    assert np.all(grown >= sphere_mask.mask) and np.all(shrunk <= sphere_mask.mask)
    jagged = corrupt_mask(sphere_mask, rng, jagged=0.5).mask
    changed = jagged ^ sphere_mask.mask
    assert changed.sum() > 20
    from scipy import ndimage
    near = ndimage.binary_dilation(boundary(sphere_mask.mask), iterations=2)
    assert np.all(near[changed])  # only the band around the edge is touched
    mosaic = corrupt_mask(sphere_mask, rng, mosaic=4).mask
    assert mosaic.sum() == pytest.approx(n, rel=0.1)
    assert np.all(mosaic[::4, ::4] == mosaic[1::4, 1::4][: mosaic[::4, ::4].shape[0], : mosaic[::4, ::4].shape[1]])
    with pytest.raises(MeasurementError, match="removed every"):
        corrupt_mask(SilhouetteMask(mask=np.eye(5, dtype=bool), K=K), rng, grow_px=-1)


# ------------------------------------------------------------- tactile noise
@pytest.mark.parametrize("pitch, lag", [(2e-5, 5), (2.32e-4, 1)])
def test_correlated_pixel_noise_has_its_variance_and_correlation_length(pitch, lag):
    """ℓ = 0.1 mm on a fine lattice (5 pixels) and on the can's stride-4 lattice (0.43 pixel, where a Gaussian
    filter of white noise is all but white): the autocorrelation at ``lag`` pixels, along and across the rows,
    is exp(−(lag·pitch)²/2ℓ²)."""
    from manipgraph.sim.tactile import correlated_noise

    ell = 1e-4
    field = correlated_noise((400, 400), pitch, 3e-5, ell, np.random.default_rng(0))
    assert np.std(field) == pytest.approx(3e-5, rel=0.05)
    expected = np.exp(-0.5 * (lag * pitch / ell) ** 2)
    for rho in (np.mean(field[:, lag:] * field[:, :-lag]) / np.mean(field ** 2),
                np.mean(field[lag:] * field[:-lag]) / np.mean(field ** 2)):
        assert rho == pytest.approx(expected, abs=0.02), (rho, expected)


@pytest.mark.parametrize("stride", [1, 4])
def test_patch_sigma_from_the_noise_model_makes_plane_fits_honest(stride):
    """A plane fitted to the patch points (offset and two slopes: what a pose sees of a flat contact) varies
    across 300 noise draws as the patch's σ says, treating the points as independent; the pixel σ alone
    would claim f times too much information."""
    from manipgraph.frontends.tactile import variance_inflation
    from manipgraph.records import TactileDepthImage
    from manipgraph.sim.tactile import correlated_noise

    pitch, ell, sigma, shape = 2e-5, 1e-4, 2e-5, (120, 160)
    rng = np.random.default_rng(1)
    fits = []
    for _ in range(300):
        depth = 5e-4 + correlated_noise(shape, pitch, sigma, ell, rng)
        image = TactileDepthImage(depth=depth, pixel_pitch=pitch, max_depth=1.5e-3, correlation_length=ell)
        patch = depth_image_to_patch(image, sigma, stride=stride)
        A = np.column_stack([np.ones(len(patch.p_S)), patch.p_S[:, :2]])
        fits.append(np.linalg.lstsq(A, patch.p_S[:, 2], rcond=None)[0])
    f = variance_inflation(stride * pitch, ell)
    assert patch.sigma == pytest.approx(sigma * np.sqrt(f)) and f > 3.0
    claimed = patch.sigma ** 2 * np.diag(np.linalg.inv(A.T @ A))
    ratio = np.var(np.array(fits), axis=0) / claimed
    assert np.all((ratio > 0.7) & (ratio < 1.3)), ratio


def test_independent_pixels_keep_the_pixel_sigma():
    from manipgraph.frontends.tactile import variance_inflation

    assert variance_inflation(2e-5, 0.0) == 1.0
    assert variance_inflation(1e-3, 1e-5) == pytest.approx(1.0)  # ℓ far below the spacing
    assert variance_inflation(1e-5, 1e-4) == pytest.approx(2 * np.pi * 100, rel=1e-3)  # 2πℓ²/Δ² when ℓ ≫ Δ


def test_patch_points_are_unbiased_where_the_noise_decides_contact():
    """A sphere pressed 0.1 mm into a pad: along the rim of the contact the true indentation goes to zero, and a
    pixel read as "in contact" because it reads more than zero reads too deep.  Over 40 draws the pixels a
    naive ``depth > 0`` keeps are biased by many standard errors; the points of ``depth_image_to_patch`` (clear
    of the censored rim) are not."""
    from manipgraph.objects import Sphere

    sphere, sigma, pitch, shape = Sphere(0.01), 2e-5, 1e-4, (40, 40)
    S_T_O = se3.pose(t=[0.0, 0.0, 0.01 - 1e-4])  # the sphere's lowest point 0.1 mm into the gel
    raycaster = Raycaster(sphere)
    truth = render_tactile_depth(raycaster, S_T_O, shape, pitch, PAD_MAX_DEPTH).depth
    rng = np.random.default_rng(4)
    naive, kept = [], []
    for _ in range(40):
        image = render_tactile_depth(raycaster, S_T_O, shape, pitch, PAD_MAX_DEPTH, sigma=sigma, rng=rng)
        naive.append((image.depth - truth)[image.depth > 0.0])
        patch = depth_image_to_patch(image, sigma)
        col = np.rint(patch.p_S[:, 0] / pitch + (shape[1] - 1) / 2).astype(int)
        row = np.rint(patch.p_S[:, 1] / pitch + (shape[0] - 1) / 2).astype(int)
        kept.append(-patch.p_S[:, 2] - truth[row, col])
    for errors, biased in ((np.concatenate(naive), True), (np.concatenate(kept), False)):
        z = errors.mean() / (sigma / np.sqrt(errors.size))
        assert (z > 10.0) if biased else (abs(z) < 3.0), (biased, z, errors.size)
