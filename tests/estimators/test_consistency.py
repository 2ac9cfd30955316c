"""NEES / ANEES bounds, efficiency bounds and the Cramér–Rao bound, against closed forms."""

import gtsam
import numpy as np
import pytest
import scipy.stats
from gtsam.symbol_shorthand import X

import manipgraph as mg
from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.estimators.consistency import (
    anees_bounds,
    crlb,
    efficiency_bounds,
    family_chi2,
    nees,
    pose_error,
    rmse,
)


def test_nees_of_a_known_error():
    P = np.diag([4.0, 1.0])
    assert nees(np.array([2.0, 1.0]), P) == pytest.approx(2.0)
    with pytest.raises(MeasurementError, match="positive definite"):
        nees(np.zeros(2), np.diag([1.0, -1.0]))


def test_anees_bounds_are_chi2_quantiles():
    lo, hi = anees_bounds(6, 50, 0.95)
    assert lo == pytest.approx(scipy.stats.chi2(300).ppf(0.025) / 50)
    assert hi == pytest.approx(scipy.stats.chi2(300).ppf(0.975) / 50)
    assert lo < 6 < hi
    with pytest.raises(EstimationError, match="n_trials"):
        anees_bounds(6, 0)


def test_efficiency_bounds_cover_gaussian_samples_at_their_rate(rng):
    """RMSE/√tr(P) of samples from N(0, P) falls inside the 90 % interval about 90 % of the time."""
    P = np.diag([1e-4, 4e-4, 9e-6])
    lo, hi = efficiency_bounds(P, 30, 0.9)
    inside = [lo <= rmse(rng.multivariate_normal(np.zeros(3), P, 30)) / np.sqrt(np.trace(P)) <= hi for _ in range(2000)]
    assert 0.87 < np.mean(inside) < 0.93


def test_crlb_of_two_priors_is_their_fused_covariance():
    graph = mg.Graph()
    truth = gtsam.Values()
    T = se3.expmap([0.1, 0.2, -0.1, 0.3, 0.0, 1.0])
    truth.insert(X(0), T)
    graph.insert(X(0), T)
    for s in (0.01, 0.02):
        graph.add(gtsam.PriorFactorPose3(X(0), T, gtsam.noiseModel.Isotropic.Sigma(6, s)))
    P = crlb(graph, truth)[X(0)]
    assert np.allclose(P, np.eye(6) / (1 / 0.01 ** 2 + 1 / 0.02 ** 2))


def test_pose_error_is_the_right_perturbation_of_the_estimate():
    T = se3.expmap([0.1, 0.2, -0.1, 0.3, 0.0, 1.0])
    xi = np.array([0.01, -0.02, 0.03, 0.001, 0.002, -0.003])
    assert np.allclose(pose_error(se3.retract(T, xi), T), xi)


@pytest.mark.parametrize("true_scale", [1.0, 2.0])
def test_family_chi2_at_the_truth_is_one_per_rank_when_the_noise_model_holds(rng, true_scale):
    """Pose priors and between factors whose measurements are drawn with the claimed σ (× ``true_scale``):
    per family, the projected whitened χ² at the truth over its rank is ≈ 1 (≈ 4 when the data are twice as
    noisy as claimed), within the χ² band of its degrees of freedom."""
    sigmas = np.array([0.01, 0.02, 0.03, 0.001, 0.002, 0.003])
    noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    graph, truth = mg.Graph(), gtsam.Values()
    poses = [se3.random_pose(rng, sigma_t=0.5) for _ in range(5)]
    for t, T in enumerate(poses):
        truth.insert(X(t), T)
        graph.insert(X(t), T)
        for _ in range(20):
            graph.add(gtsam.PriorFactorPose3(X(t), T.compose(se3.expmap(true_scale * sigmas * rng.normal(size=6))),
                                             noise))
        if t:
            measured = poses[t - 1].between(T).compose(se3.expmap(true_scale * sigmas * rng.normal(size=6)))
            graph.add(gtsam.BetweenFactorPose3(X(t - 1), X(t), measured, noise))
    stats = family_chi2(graph, truth)
    for family, (chi2_sum, rank) in stats.items():
        lo, hi = scipy.stats.chi2.ppf([0.0005, 0.9995], rank) * true_scale ** 2
        assert lo < chi2_sum < hi, (family, chi2_sum / rank, rank)
    assert sum(rank for _, rank in stats.values()) == 6 * (5 * 20 + 4)
