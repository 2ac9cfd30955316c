"""Tactile patch factor: Jacobians (unweighted and with frozen IRLS weights), per-point robustness, bad input."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import G, X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import FactorError, MeasurementError
from manipgraph.factors.tactile_patch import point_weights, tactile_patch
from manipgraph.records import ContactPoints, TactilePatch
from manipgraph.testing import SURFACE_STEP as STEP
from manipgraph.testing import analytic_jacobians, check_jacobians_random, grid_patch, near_box_edges, random_chain

CUBE = mg.objects.get("rubiks_cube")
CAN = mg.objects.get("tomato_soup_can")


def patch_points(model, rng, mode: str, n: int = 40) -> np.ndarray:
    """Object-frame points of a patch: random on the surface, straddling box edges, or on one flat face."""
    if mode == "edges":
        return near_box_edges(rng, model.extent[0] / 2, n)[0]
    p, _ = model.surface_samples(n, int(rng.integers(2**31)))
    if mode == "face":
        p[:, 2] = model.extent[2] / 2
    return p + rng.normal(0, 3e-4, p.shape)


@pytest.mark.parametrize("model, mode", [(CUBE, "random"), (CUBE, "edges"), (CUBE, "face"), (CAN, "random")],
                         ids=["cube", "cube-edges", "cube-face", "can"])
@pytest.mark.parametrize("mount_key", [False, True])
def test_jacobians_unweighted(model, mode, mount_key):
    def build(rng):
        values, mount, S_T_O = random_chain(rng, mount_key)
        rec = TactilePatch(p_S=se3.transform_points(S_T_O, patch_points(model, rng, mode)), sigma=2e-4)
        return tactile_patch(G(0), X(0), rec, model, mount=mount, point_kernel=None).factor, values
    assert check_jacobians_random(build, n=20, seed=31, step=STEP) == 20


@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_weighted_jacobian_is_the_unweighted_one_scaled_by_frozen_weights(kernel):
    """IRLS: rows are √w·∂d/∂ξ with w from the current residuals, held constant (20 configurations)."""
    rng = np.random.default_rng(32)
    for _ in range(20):
        values, mount, S_T_O = random_chain(rng)
        p_O = patch_points(CUBE, rng, "random", 30)
        p_O[:6] += rng.normal(0, 3e-3, (6, 3))  # outliers, well past the kernel threshold
        rec = TactilePatch(p_S=se3.transform_points(S_T_O, p_O), sigma=2e-4)
        plain = tactile_patch(G(0), X(0), rec, CUBE, mount=mount, point_kernel=None).factor
        robust = tactile_patch(G(0), X(0), rec, CUBE, mount=mount, point_kernel=kernel, point_k=2.0).factor
        u = np.asarray(plain.whitenedError(values))
        w = point_weights(u, kernel, 2.0)
        assert np.any(w < 0.5) and np.any(w == 1.0 if kernel == "huber" else w > 0.9)
        assert np.allclose(np.asarray(robust.whitenedError(values)), np.sqrt(w) * u)
        J_plain, J_robust = analytic_jacobians(plain, values), analytic_jacobians(robust, values)
        for key in (G(0), X(0)):
            assert np.allclose(J_robust[key], np.sqrt(w)[:, None] * J_plain[key])


def test_point_weights():
    u = np.array([0.0, 0.5, -1.0, 3.0, -10.0])
    assert np.allclose(point_weights(u, "huber", 1.0), [1.0, 1.0, 1.0, 1 / 3, 0.1])
    assert np.allclose(point_weights(u, "cauchy", 2.0), 1.0 / (1.0 + (u / 2.0) ** 2))


def _solve_height(patch: TactilePatch, **kwargs) -> float:
    """Object pose from a patch on the cube's top face; returns the error of the observed height (m)."""
    values = gtsam.Values()
    values.insert(G(0), gtsam.Pose3())
    values.insert(X(0), gtsam.Pose3())
    graph = gtsam.NonlinearFactorGraph()
    graph.add(tactile_patch(G(0), X(0), patch, CUBE, mount=gtsam.Pose3(), **kwargs).factor)
    graph.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    graph.add(gtsam.PriorFactorPose3(X(0), gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 0.1)))
    start = gtsam.Values(values)
    start.update(X(0), se3.expmap([0.01, -0.01, 0.0, 0.0, 0.0, 0.002]))
    return float(gtsam.LevenbergMarquardtOptimizer(graph, start).optimize().atPose3(X(0)).translation()[2])


def test_per_point_weights_reject_outliers_one_factor_kernel_cannot():
    """20 % of the points of one patch pressed 3 mm too deep: Cauchy IRLS keeps the height, plain LS and a
    whole-factor kernel are pulled by the outliers."""
    rng = np.random.default_rng(33)
    p = grid_patch() + [0.0, 0.0, CUBE.extent[2] / 2]
    p[:, 2] += rng.normal(0, 1e-4, len(p))
    p[rng.choice(len(p), 20, replace=False), 2] -= 3e-3
    patch = TactilePatch(p_S=p, sigma=1e-4)
    plain = abs(_solve_height(patch, point_kernel=None))
    whole = abs(_solve_height(patch, point_kernel=None, robust="cauchy", robust_k=2.0))
    per_point = abs(_solve_height(patch, point_kernel="cauchy", point_k=2.0))
    assert plain > 4e-4
    assert whole > 4e-4
    assert per_point < 3e-5


@pytest.mark.parametrize("overrides, error, match", [
    (dict(patch=TactilePatch(p_S=np.full((5, 3), 0.02), sigma=1e-4)), FactorError, "all 5 points of patch.p_S coincide"),
    (dict(patch=ContactPoints(p_S=np.eye(3) * 0.01, sigma=1e-4)), FactorError,
     "patch must be a manipgraph.records.TactilePatch, got ContactPoints"),
    (dict(point_kernel="tukey"), FactorError, "point_kernel must be 'huber', 'cauchy' or None"),
    (dict(point_k=0.0), FactorError, "point_k must be a finite number > 0"),
    (dict(X_key=G(0)), FactorError, "must be distinct"),
    (dict(mount=gtsam.Rot3()), FactorError, "mount must be the sensor pose on the gripper"),
    (dict(mount=X(0)), FactorError, "must be distinct"),
])
def test_bad_arguments_are_refused(overrides, error, match):
    args = dict(G_key=G(0), X_key=X(0), patch=TactilePatch(p_S=grid_patch(n=3), sigma=1e-4), model=CUBE,
                mount=gtsam.Pose3()) | overrides
    with pytest.raises(error, match=match):
        tactile_patch(args.pop("G_key"), args.pop("X_key"), args.pop("patch"), args.pop("model"), **args)


@pytest.mark.parametrize("p_S, match", [
    (np.zeros((0, 3)), "p_S: needs at least 3 entries, got 0"),
    (np.zeros((2, 3)), "p_S: needs at least 3 entries, got 2"),
    (np.zeros((4, 2)), r"p_S: expected shape \(N, 3\)"),
    (np.array([[0.0, 0.0, np.inf]] * 3), "p_S: contains NaN or inf"),
    (np.full((3, 3), 40.0), "looks like millimetres"),
])
def test_invalid_patches_are_refused_by_the_record(p_S, match):
    with pytest.raises(MeasurementError, match=match):
        tactile_patch(G(0), X(0), TactilePatch(p_S=p_S, sigma=1e-4), CUBE, mount=gtsam.Pose3())


def test_residual_dimension_is_the_point_count_and_vanishes_on_the_surface():
    values = gtsam.Values()
    values.insert(G(0), gtsam.Pose3())
    values.insert(X(0), gtsam.Pose3())
    p = grid_patch() + [0.0, 0.0, CUBE.extent[2] / 2]
    f = tactile_patch(G(0), X(0), TactilePatch(p_S=p, sigma=1e-4), CUBE, mount=gtsam.Pose3())
    assert f.family == "tactile_patch" and f.factor.dim() == len(p)
    assert np.allclose(f.factor.unwhitenedError(values), 0.0, atol=1e-15)


@pytest.mark.parametrize("model", [CUBE, CAN], ids=["cube", "can"])
def test_nan_pose_is_a_factor_error_not_a_crash(model, rng):
    """The factors skip the SDF's input validation (their points come from validated records); a NaN pose
    must still end as the wrapper's non-finite-residual FactorError before GTSAM sees a number."""
    values, mount, S_T_O = random_chain(rng)
    factor = tactile_patch(G(0), X(0), TactilePatch(grid_patch(), 2e-4), model, mount=mount).factor
    bad = gtsam.Values()
    bad.insert(G(0), values.atPose3(G(0)))
    bad.insert(X(0), gtsam.Pose3(gtsam.Rot3(), np.array([np.nan, 0.0, 0.0])))
    for evaluate in (factor.linearize, factor.error):
        with pytest.raises(FactorError, match="non-finite residual"):
            evaluate(bad)


def test_unchecked_query_equals_the_validated_one(rng):
    p = rng.uniform(-0.05, 0.05, (300, 3))
    for model in (CUBE, CAN):
        for a, b in zip(model.sdf_and_gradient(p), model.sdf_and_gradient_unchecked(p), strict=True):
            assert np.array_equal(a, b)
