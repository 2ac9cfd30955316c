"""Silhouette factor (SilRef eq. 1): zero at the true silhouette, convergence, Jacobians, fixed dimension, bad input."""

import dataclasses

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X
from scipy import ndimage

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError
from manipgraph.factors.silhouette import ray_bases, silhouette
from manipgraph.factors.vision import VisibleSurface, camera_in_object
from manipgraph.frontends.silhouette import mask_to_rays
from manipgraph.geometry import OrientedBox
from manipgraph.records import SilhouetteRays
from manipgraph.sim.camera import render_silhouette
from manipgraph.sim.raycast import Raycaster
from manipgraph.testing import check_jacobians_random

SIGMA = 1e-3
K = np.array([[600.0, 0.0, 320.0], [0.0, 600.0, 240.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def box():
    """A 60 × 40 × 30 mm box: no rotational symmetry a small perturbation could hide in."""
    return mg.objects.Box([0.06, 0.04, 0.03])


def _values(W_T_C, W_T_O, camera=None):
    camera = C(0) if camera is None else camera
    v = gtsam.Values()
    v.insert(camera, W_T_C)
    v.insert(X(0), W_T_O)
    return v


def _rendered_rays(model, W_T_C, W_T_O, stride=2):
    """The front-end chain: the model's true mask in a 640×480 pinhole image, then a ray per ``stride``-th pixel."""
    mask = render_silhouette(Raycaster(model), W_T_C.between(W_T_O), K, (480, 640))
    return mask_to_rays(mask, SIGMA, stride=stride)


def _rays_to_visible_samples(model, W_T_C, W_T_O, n, seed):
    surface = VisibleSurface(model, n, seed, "truth")
    q_C = se3.relative_points(W_T_O, W_T_C, surface.points_O[surface.mask(camera_in_object(W_T_C, W_T_O))])
    return q_C / np.linalg.norm(q_C, axis=1, keepdims=True)


def _view(rng, distance=0.3):
    W_T_O = se3.random_pose(rng, sigma_rot=1.0, sigma_t=0.1)
    eye = rng.normal(size=3)
    return se3.look_at(W_T_O.transformFrom(distance * eye / np.linalg.norm(eye)), W_T_O.translation(), rng.normal(size=3)), W_T_O


def test_residual_dimension_is_fixed_and_zero_at_the_truth_for_rays_through_the_visible_samples(rng, box):
    W_T_C, W_T_O = _view(rng)
    d_C = _rays_to_visible_samples(box, W_T_C, W_T_O, 400, seed=3)
    f = silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=400, seed=3)
    assert f.family == "silhouette" and f.keys == (C(0), X(0))
    r = f.factor.unwhitenedError(_values(W_T_C, W_T_O))
    assert r.shape == (2 * (len(d_C) + 400),)
    assert np.max(np.abs(r)) < 1e-12
    moved = f.factor.unwhitenedError(_values(W_T_C, W_T_O.compose(se3.expmap([0.05, 0, 0, 0.002, 0, 0]))))
    assert moved.shape == r.shape and np.max(np.abs(moved)) > 1e-4


def test_rendered_silhouette_is_fitted_best_at_the_truth(rng, box):
    """Rays of a rendered mask: the loss is ~0 at the true pose and at least doubles at ±3 mm / ±3° on every axis."""
    W_T_C, W_T_O = _view(rng)
    rays = _rendered_rays(box, W_T_C, W_T_O)
    assert 1000 < len(rays.d_C) < 5000
    f = silhouette(C(0), X(0), rays, box, n_samples=2000)
    rms = lambda T: np.sqrt(2.0 * f.factor.error(_values(W_T_C, T))) * SIGMA  # SilRef's loss as an RMS distance
    at_truth = rms(W_T_O)
    assert at_truth < 1e-4  # every ray hits the object; samples off their pixel by under half a pixel
    for xi in np.concatenate([np.diag([np.radians(3.0)] * 3 + [0.003] * 3)] * 2) * np.repeat([1, -1], 6)[:, None]:
        assert rms(W_T_O.compose(se3.expmap(xi))) > 2.0 * at_truth, xi


def test_perturbed_pose_converges_back_with_two_cameras(rng, box):
    """Two views 90° apart (SilRef: one silhouette leaves depth weak): LM from 4 mm / 4° back to the truth."""
    W_T_O = se3.expmap([0.2, -0.4, 0.9, 0.5, 0.0, 0.1])
    cameras = [se3.look_at(W_T_O.translation() + 0.3 * np.array(d), W_T_O.translation()) for d in
               ([1.0, 0.0, 0.5], [0.0, 1.0, 0.5])]
    graph, init = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for i, W_T_C in enumerate(cameras):
        graph.add(gtsam.PriorFactorPose3(C(i), W_T_C, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
        rays = _rendered_rays(box, W_T_C, W_T_O)
        graph.add(silhouette(C(i), X(0), rays, box, n_samples=2000, seed=i).factor)
        init.insert(C(i), W_T_C)
    start = W_T_O.compose(se3.expmap(np.r_[np.radians([4.0, -3.0, 2.0]), [0.004, -0.003, 0.002]]))
    init.insert(X(0), start)
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(50)
    est = gtsam.LevenbergMarquardtOptimizer(graph, init, params).optimize().atPose3(X(0))
    err0, err = se3.local(W_T_O, start), se3.local(W_T_O, est)
    assert np.linalg.norm(err[3:]) < 0.25 * np.linalg.norm(err0[3:]) and np.linalg.norm(err[3:]) < 5e-4
    assert np.linalg.norm(err[:3]) < 0.25 * np.linalg.norm(err0[:3]) and np.linalg.norm(err[:3]) < np.radians(1.0)


def test_silhouette_jacobians(rng, box):
    """Small sets (so nearest-neighbour ties under the ±1e-7 probe are improbable), rays partly off the object."""
    cases = iter(["random"] * 14 + ["noise_free"] * 3 + ["on_axis"] * 3 + ["close"] * 4)

    def build(rng):
        case = next(cases)
        W_T_C, W_T_O = _view(rng, distance=0.08 if case == "close" else 0.3)
        if case == "on_axis":  # object centre on the optical axis, camera looking down a face normal
            W_T_C = se3.look_at(W_T_O.transformFrom([0.0, 0.0, 0.3]), W_T_O.translation(), rng.normal(size=3))
        truth = W_T_O.compose(se3.expmap(np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.003, 3)]))
        d_C = _rays_to_visible_samples(box, W_T_C, truth, 120, seed=int(rng.integers(1000)))
        if case != "noise_free":
            d_C = d_C + rng.normal(0, 0.01, d_C.shape)
            d_C /= np.linalg.norm(d_C, axis=1, keepdims=True)
        seed = int(rng.integers(1000))
        return silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=80, seed=seed).factor, \
            _values(W_T_C, truth if case == "noise_free" else W_T_O)

    assert check_jacobians_random(build, n=24, seed=5, step=1e-7) == 24


def test_point_weight_discounts_a_lost_part_of_the_mask(rng, box):
    """A mask that lost half the object: the rays left all hit it, so with point_weight 0 the truth costs nothing,
    while SilRef's full loss charges the unexplained visible half; at 0.5 a quarter of that."""
    W_T_C, W_T_O = _view(rng)
    rays = _rendered_rays(box, W_T_C, W_T_O)
    kept = rays.d_C[rays.d_C[:, 0] < np.median(rays.d_C[:, 0])]  # the left half of the image's object pixels
    lost = SilhouetteRays(d_C=kept, sigma=SIGMA)
    cost = {w: silhouette(C(0), X(0), lost, box, n_samples=2000, point_weight=w).factor.error(_values(W_T_C, W_T_O))
            for w in (0.0, 0.5, 1.0)}
    assert cost[0.0] < 1e-9 * cost[1.0] and cost[1.0] > 1.0
    assert cost[0.5] == pytest.approx(0.25 * cost[1.0], rel=1e-9)
    with pytest.raises(FactorError, match="point_weight must be a number in \\[0, 1\\]"):
        silhouette(C(0), X(0), lost, box, point_weight=1.5)


def test_scale_caps_the_cost_of_a_lost_part(rng, box):
    """The Geman–McClure kernel: each unexplained point costs at most c² (SilRef's loss charges d²), and a
    scale far above every offset is SilRef's loss."""
    W_T_C, W_T_O = _view(rng)
    rays = _rendered_rays(box, W_T_C, W_T_O)
    lost = SilhouetteRays(d_C=rays.d_C[rays.d_C[:, 0] < np.median(rays.d_C[:, 0])], sigma=SIGMA)
    n = 2000

    def cost(scale, T=W_T_O):
        return silhouette(C(0), X(0), lost, box, n_samples=n, scale=scale).factor.error(_values(W_T_C, T))
    c = 0.002
    assert cost(c) < cost(None)
    assert cost(c) <= c ** 2 / SIGMA ** 2 / 4 + 1e-12  # ½ · (1/(2|P*|)) · Σ c² / σ² over at most |P*| points
    assert cost(100.0) == pytest.approx(cost(None), rel=1e-6)
    with pytest.raises(FactorError, match="scale must be a positive number"):
        silhouette(C(0), X(0), lost, box, scale=-1.0)


def _noisy_view(rng, box):
    """A random view, rays to the visible samples of the object at a pose near ``W_T_O`` (5 cm, 3 mrad), each
    ray's direction perturbed by 0.01: the linearisation point is off the rays' own pose."""
    W_T_C, W_T_O = _view(rng)
    truth = W_T_O.compose(se3.expmap(np.r_[rng.normal(0, 0.05, 3), rng.normal(0, 0.003, 3)]))
    d_C = _rays_to_visible_samples(box, W_T_C, truth, 120, seed=int(rng.integers(1000)))
    d_C = d_C + rng.normal(0, 0.01, d_C.shape)
    return W_T_C, W_T_O, d_C / np.linalg.norm(d_C, axis=1, keepdims=True)


@pytest.mark.parametrize("scale", [None, 0.002])
def test_silhouette_jacobians_with_a_point_weight(rng, box, scale):
    """With a point weight, and with the Geman–McClure kernel (scale 2 mm: the random offsets below put pairs
    on both sides of it)."""
    def build(rng):
        W_T_C, W_T_O, d_C = _noisy_view(rng, box)
        f = silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=80,
                       seed=int(rng.integers(1000)), point_weight=float(rng.uniform(0.1, 0.9)),
                       scale=scale)
        return f.factor, _values(W_T_C, W_T_O)

    assert check_jacobians_random(build, n=6, seed=11, step=1e-7) == 6


def test_ray_bases_are_orthonormal_and_perpendicular(rng):
    d = rng.normal(size=(200, 3))
    d[:3] = np.eye(3)  # axis-aligned rays: the helper axis must not be parallel
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    B = ray_bases(d)
    assert np.allclose(np.einsum("nkj,nlj->nkl", B, B), np.eye(2))
    assert np.allclose(np.einsum("nkj,nj->nk", B, d), 0.0)


def test_camera_inside_the_object_is_refused(box):
    f = silhouette(C(0), X(0), SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=SIGMA), box, n_samples=50)
    with pytest.raises(FactorError, match=r"silhouette: no model point is visible .*\['c0', 'x0'\]"):
        f.factor.error(_values(gtsam.Pose3(), gtsam.Pose3()))


@pytest.mark.parametrize("build, err, msg", [
    (lambda m: SilhouetteRays(d_C=[[0.0, 0.0, 1.0], [np.nan, 0.0, 1.0]], sigma=SIGMA), MeasurementError, "d_C: contains NaN"),
    (lambda m: SilhouetteRays(d_C=[[0.0, 1.0], [1.0, 0.0]], sigma=SIGMA), MeasurementError, r"d_C: expected shape \(N, 3\)"),
    (lambda m: SilhouetteRays(d_C=[[0.0, 0.0, 1.0], [0.0, 0.0, 0.0]], sigma=SIGMA), MeasurementError, "d_C: zero-length direction at index 1"),
    (lambda m: SilhouetteRays(d_C=[[0.0, 0.0, 2.0]], sigma=SIGMA), MeasurementError, "d_C: directions must be unit vectors"),
    (lambda m: SilhouetteRays(d_C=np.zeros((0, 3)), sigma=SIGMA), MeasurementError, "d_C: needs at least 1 entries"),
    (lambda m: SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=0.0), MeasurementError, "sigma: must be a finite number > 0"),
    (lambda m: silhouette(C(1), C(1), SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=SIGMA), m), FactorError, "X_key and C_key are the same key c1"),
    (lambda m: silhouette(C(0), X(0), np.array([[0.0, 0.0, 1.0]]), m), FactorError, "rays must be a manipgraph.records.SilhouetteRays"),
    (lambda m: silhouette(C(0), X(0), SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=SIGMA), m, n_samples=2.5), FactorError, "n_samples must be a positive int"),
])
def test_bad_input_is_refused_naming_the_field(build, err, msg, box):
    with pytest.raises(err, match=msg):
        build(box)


def _box_between(W_T_C, W_T_O, rng, half=(0.004, 0.004, 0.004)):
    """A small occluder box in C on the ray to the object's centre, a third of the way there."""
    c_C = W_T_C.transformTo(W_T_O.translation())
    R = se3.expmap(np.r_[rng.normal(size=3), 0, 0, 0]).rotation().matrix()
    return OrientedBox(R, c_C / 3.0, np.array(half))


def test_occluder_box_excuses_the_samples_behind_it_only(rng, box):
    """A mask with no rays at all near the object's centre (a finger in front of it): without occluders the
    visible samples behind the box are charged as outside the mask; with the box they are excused (zero rows),
    while the samples beside it, outside the shrunken mask too, are still charged."""
    W_T_C, W_T_O = _view(rng)
    rays = _rendered_rays(box, W_T_C, W_T_O)
    occ = _box_between(W_T_C, W_T_O, rng)
    hidden_ray = occ.hides(rays.d_C * 10.0)  # rays (as far points) that the box covers
    beside = np.abs(np.arctan2(rays.d_C[:, 0], rays.d_C[:, 2]) - np.arctan2(occ.centre_A[0], occ.centre_A[2])) < 0.03
    assert hidden_ray.sum() > 20
    kept = SilhouetteRays(d_C=rays.d_C[~(hidden_ray | beside)], sigma=SIGMA)  # the box's shadow and a strip beside
    n = 2000
    surface = VisibleSurface(box, n, 0, "truth")
    visible = surface.mask(camera_in_object(W_T_C, W_T_O))
    q_C = se3.relative_points(W_T_O, W_T_C, surface.points_O)
    behind = visible & occ.hides(q_C)
    assert behind.sum() > 10

    def rows(occluders):
        f = silhouette(C(0), X(0), kept, box, n_samples=n, seed=0, occluders=occluders)
        r = f.factor.unwhitenedError(_values(W_T_C, W_T_O)).reshape(-1, 2)[len(kept.d_C):]
        return np.linalg.norm(r, axis=1) > 0.0
    without, with_box = rows([]), rows([occ])
    assert without[behind].mean() > 0.5  # charged: the mask lost them
    assert not with_box[behind].any()  # excused: the box hides them
    charged_beside = with_box & visible & ~behind
    assert charged_beside.sum() > 10 and np.array_equal(charged_beside, without & ~behind)


def test_silhouette_jacobians_with_occluders(rng, box):
    """Occluder boxes hiding part of the object: the Jacobians of the samples left."""
    def build(rng):
        W_T_C, W_T_O, d_C = _noisy_view(rng, box)
        occ = [_box_between(W_T_C, W_T_O, rng, half=(0.006, 0.004, 0.005))]
        f = silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=80,
                       seed=int(rng.integers(1000)), scale=0.002, occluders=occ)
        return f.factor, _values(W_T_C, W_T_O)

    assert check_jacobians_random(build, n=6, seed=13, step=1e-7) == 6


_BOX = OrientedBox(np.eye(3), np.zeros(3), np.full(3, 0.01))


@pytest.mark.parametrize("occluders, msg", [
    (_BOX, "occluders must be a sequence"),
    ([np.eye(3)], r"occluders\[0\] must be a manipgraph.geometry.OrientedBox"),
    ([_BOX, OrientedBox(np.eye(3), np.zeros(3), [0.01, 0.0, 0.01])], r"occluders\[1\].half: half extents must be > 0"),
    ([OrientedBox(np.eye(3), [0.0, np.nan, 0.1], _BOX.half)], r"occluders\[0\].centre_A: .*NaN"),
    ([OrientedBox(np.eye(3), np.zeros(2), _BOX.half)], r"occluders\[0\].centre_A: expected shape \(3,\)"),
    ([OrientedBox(2.0 * np.eye(3), np.zeros(3), _BOX.half)], r"occluders\[0\].R_A_B: rotation is not orthonormal"),
])
def test_bad_occluders_are_refused_naming_the_field(occluders, msg, box):
    with pytest.raises(FactorError, match=msg):
        silhouette(C(0), X(0), SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=SIGMA), box, occluders=occluders)


def _mask_less_a_disc(model, W_T_C, W_T_O, fraction, stride=2):
    """The rendered 640 × 480 mask of ``model`` less a disc centred on its centroid pixel, of radius ``fraction`` ×
    the silhouette's larger half-extent (a segmenter that lost a part), and the rays of what is left."""
    mask = render_silhouette(Raycaster(model), W_T_C.between(W_T_O), K, (480, 640))
    v, u = np.nonzero(mask.mask)
    radius = fraction * max(np.ptp(v), np.ptp(u)) / 2.0
    rows, cols = np.mgrid[0:480, 0:640]
    lost = (rows - v.mean()) ** 2 + (cols - u.mean()) ** 2 <= radius ** 2
    kept = dataclasses.replace(mask, mask=mask.mask & ~lost)
    return mask_to_rays(kept, SIGMA, stride=stride), lost


def test_a_lost_disc_is_excused_and_an_intact_mask_costs_as_before(rng, box):
    """A mask that lost a disc of half the silhouette's half-extent: with one fault allowed (radius that
    fraction, 3 px margin) the truth costs what an intact mask's truth costs (the lost points excused), without
    it the lost disc is charged; on the intact mask the fault model changes the loss little at the truth and
    not at all 3 mm / 3° away, where no disc holds the misfit."""
    W_T_C, W_T_O = _view(rng)
    lost_rays, lost = _mask_less_a_disc(box, W_T_C, W_T_O, 0.5)
    intact = _rendered_rays(box, W_T_C, W_T_O)
    assert lost.sum() > 1000
    image = (K, (480, 640))

    def cost(rays, T=W_T_O, **kw):
        return silhouette(C(0), X(0), rays, box, n_samples=2000, image=image, scale=0.002,
                          **kw).factor.error(_values(W_T_C, T))
    fault = dict(faults=1, fault_radius=0.5, fault_margin_px=3.0)
    assert cost(lost_rays) > 50.0 * cost(intact)
    assert cost(lost_rays, **fault) < 2.0 * cost(intact) + 1e-6
    assert cost(intact, **fault) <= cost(intact)
    far = W_T_O.compose(se3.expmap(np.r_[np.radians([3.0, 0.0, 0.0]), [0.003, 0.0, 0.0]]))
    assert cost(intact, far, **fault) > 0.5 * cost(intact, far) > 10.0 * cost(intact)


def test_a_fault_that_costs_less_than_its_prior_odds_is_not_excused(rng, box):
    """ln((1 − p)/p) is the threshold: a fault prior so small that no lost disc's cost exceeds it leaves the
    loss exactly the fault-unaware one; at p = 0.5 the disc is taken."""
    W_T_C, W_T_O = _view(rng)
    rays, _ = _mask_less_a_disc(box, W_T_C, W_T_O, 0.5)
    image = (K, (480, 640))

    def cost(**kw):
        return silhouette(C(0), X(0), rays, box, n_samples=2000, image=image, **kw).factor.error(
            _values(W_T_C, W_T_O))
    unaware = cost()
    assert np.log((1 - 1e-300) / 1e-300) > unaware  # the threshold exceeds the whole lost disc's cost
    assert cost(faults=1, fault_radius=0.5, fault_margin_px=3.0, fault_prior=1e-300) == unaware
    assert cost(faults=1, fault_radius=0.5, fault_margin_px=3.0, fault_prior=0.5) < 0.1 * unaware


def test_silhouette_jacobians_with_faults(rng, box):
    """A lost disc excused at every evaluation: the Jacobians of the rows left (the choice held constant)."""
    def build(rng):
        W_T_C, W_T_O, d_C = _noisy_view(rng, box)
        d_C = d_C[d_C[:, 0] < np.median(d_C[:, 0])]  # half the mask lost: a large misfit for the disc to take
        f = silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=80,
                       seed=int(rng.integers(1000)), scale=0.002, image=(K, (480, 640)), faults=2,
                       fault_radius=0.3)
        return f.factor, _values(W_T_C, W_T_O)

    assert check_jacobians_random(build, n=6, seed=17, step=1e-7) == 6


@pytest.mark.parametrize("kw, msg", [
    (dict(faults=-1), "faults must be an int ≥ 0"),
    (dict(faults=1.5), "faults must be an int ≥ 0"),
    (dict(faults=1, image=None), r"faults > 0 or boundary_px > 0 needs image=\(K, \(H, W\)\)"),
    (dict(boundary_px=2, image=None), r"faults > 0 or boundary_px > 0 needs image"),
    (dict(boundary_px=-1), "boundary_px must be an int ≥ 0"),
    (dict(faults=1, fault_radius=0.0), "fault_radius must be a positive fraction"),
    (dict(faults=1, fault_margin_px=-1.0), "fault_margin_px must be a number of pixels ≥ 0"),
    (dict(faults=1, fault_prior=1.0), r"fault_prior must be a probability in \(0, 1\)"),
])
def test_bad_fault_settings_are_refused_naming_the_field(kw, msg, box):
    kw = {"image": (K, (480, 640)), **kw}
    with pytest.raises(FactorError, match=msg):
        silhouette(C(0), X(0), SilhouetteRays(d_C=[[0.0, 0.0, 1.0]], sigma=SIGMA), box, **kw)


@pytest.mark.parametrize("grow", [3, -3])
def test_a_grown_or_eroded_mask_is_excused_within_the_boundary_offset(rng, box, grow):
    """The rendered mask dilated (eroded) by 3 px as a whole: the fault-unaware loss charges the truth for the
    rim of mask pixels off the object (of visible points off the mask); with boundary_px 3 the truth costs
    almost nothing, and a pose 4 mm / 4° away still costs several times the truth under either model."""
    W_T_C, W_T_O = _view(rng)
    mask = render_silhouette(Raycaster(box), W_T_C.between(W_T_O), K, (480, 640))
    changed = (ndimage.binary_dilation if grow > 0 else ndimage.binary_erosion)(mask.mask, iterations=abs(grow))
    rays = mask_to_rays(dataclasses.replace(mask, mask=changed), SIGMA)
    image = (K, (480, 640))

    def cost(T=W_T_O, **kw):
        return silhouette(C(0), X(0), rays, box, n_samples=3000, image=image, scale=0.002,
                          **kw).factor.error(_values(W_T_C, T))
    far = W_T_O.compose(se3.expmap(np.r_[np.radians([0.0, 4.0, 0.0]), [0.004, 0.0, 0.0]]))
    assert cost() > 0.01
    assert cost(boundary_px=3) < 0.1 * cost()  # the samples' rounding to pixels leaves a few half a pixel beyond
    assert cost(far, boundary_px=3) > 0.1 * cost(far)
    assert cost(far, boundary_px=3) > 3.0 * cost(boundary_px=3)


def test_silhouette_jacobians_with_a_boundary_offset(rng, box):
    """The boundary offset chosen at every evaluation: the Jacobians of the rows left."""
    def build(rng):
        W_T_C, W_T_O, d_C = _noisy_view(rng, box)
        f = silhouette(C(0), X(0), SilhouetteRays(d_C=d_C, sigma=SIGMA), box, n_samples=80,
                       seed=int(rng.integers(1000)), scale=0.002, image=(K, (480, 640)), boundary_px=2, faults=1,
                       fault_radius=0.3)
        return f.factor, _values(W_T_C, W_T_O)

    assert check_jacobians_random(build, n=6, seed=19, step=1e-7) == 6
