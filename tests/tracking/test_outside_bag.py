"""A recording written with rosbags alone (tests/tracking/outside.py), tracked as a user would: the ROS
covariance convention, consistency (NEES) and an independent GTSAM chain built here."""

import gtsam
import numpy as np
import pytest
from gtsam.symbol_shorthand import C, X
from scipy import stats

from manipgraph.io import rig as rig_file
from manipgraph.metrics import ate
from manipgraph.tracking.pipeline import track

from . import outside

N = 200


def _nees(truth, poses, covs) -> float:
    """Mean over steps of eᵀ Σ⁻¹ e, e = Log(T̂⁻¹ T) (body frame: the covariances' perturbation)."""
    e = [gtsam.Pose3.Logmap(P.between(T)) for T, P in zip(truth, poses)]
    return float(np.mean([v @ np.linalg.solve(S, v) for v, S in zip(e, covs)]))


def _band(n: int) -> tuple[float, float]:
    """95 % band of the mean of ``n`` χ²(6) values."""
    return stats.chi2.ppf(0.025, 6 * n) / n, stats.chi2.ppf(0.975, 6 * n) / n


def _body_cov(C_T_O: gtsam.Pose3, cov_C: np.ndarray) -> np.ndarray:
    """[θ; t] about the camera's axes → [ω; v] about the object's (first order: R̂ᵀ on both blocks)."""
    R = C_T_O.rotation().matrix()
    J = np.kron(np.eye(2), R.T)
    return J @ cov_C @ J.T


def _chain(data: outside.Outside, keep=lambda k: True):
    """The batch and the iSAM2 solution of the same problem, built here with plain GTSAM."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(C(0), outside.W_T_C, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    values.insert(C(0), outside.W_T_C)
    params = gtsam.ISAM2Params()  # the online tracker's documented iSAM2 settings
    params.setRelinearizeThreshold(0.01)
    params.relinearizeSkip = 10
    isam = gtsam.ISAM2(params)
    online = []
    for k, (t, z) in enumerate(zip(data.stamps, data.C_T_O)):
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if k == 0:
            g.add(graph.at(0))
            v.insert(C(0), outside.W_T_C)
        start = outside.W_T_C.compose(z) if k == 0 or keep(k) else online[-1]
        v.insert(X(k), start)
        if keep(k):
            g.add(gtsam.BetweenFactorPose3(C(0), X(k), z,
                                           gtsam.noiseModel.Gaussian.Covariance(_body_cov(z, data.cov_C))))
        if k:
            dt = t - data.stamps[k - 1]
            sig = np.sqrt(dt) * np.r_[[outside.SIGMA_ROT] * 3, [outside.SIGMA_TRANS] * 3]
            g.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), gtsam.Pose3(), gtsam.noiseModel.Diagonal.Sigmas(sig)))
        isam.update(g, v)
        online.append(isam.calculateEstimate().atPose3(X(k)))
        for i in range(g.size()):
            if k or i:
                graph.add(g.at(i))
        values.insert(X(k), start)
    batch = gtsam.LevenbergMarquardtOptimizer(graph, values).optimize()
    return online, [batch.atPose3(X(k)) for k in range(len(data.stamps))]


@pytest.fixture(scope="module")
def clean(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("outside")
    data = outside.write(tmp / "clean", N, seed=3)
    result = track(tmp / "clean", rig_file.parse(outside.rig_data()), tmp / "out")
    return data, result


def test_header_frame_covariances_give_consistent_estimates(clean):
    from manipgraph.io import tum

    data, result = clean
    lo, hi = _band(N)
    for name, poses in (("online", result.online), ("smoothed", result.smoothed)):
        covs = np.load(result.out / f"{name}_cov.npz")["covariance"]
        nees = _nees(data.truth, poses, covs)
        assert lo < nees < hi, (name, nees, (lo, hi))
    assert np.allclose(tum.read_trajectory(result.out / "ground_truth.tum")[0], data.stamps)


def test_track_equals_an_independent_gtsam_chain(clean):
    data, result = clean
    online, batch = _chain(data)
    assert result.errors["smoothed"]["ate_m"] == pytest.approx(ate(data.truth, batch), abs=1e-6, rel=0)
    assert result.errors["online"]["ate_m"] == pytest.approx(ate(data.truth, online), abs=1e-6, rel=0)
    assert result.errors["smoothed"]["ate_m"] < 0.8 * result.errors["online"]["ate_m"]  # smoothing helps
