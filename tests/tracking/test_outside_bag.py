"""A recording written with rosbags alone (tests/tracking/outside.py), tracked as a user would: the ROS
covariance convention, consistency (NEES) and an independent GTSAM chain built here."""

import json
import re

import gtsam
import numpy as np
import pytest
import yaml
from gtsam.symbol_shorthand import C, X
from scipy import stats

from manipgraph.errors import MeasurementError
from manipgraph.io import rig as rig_file
from manipgraph.metrics import ate, position_error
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
    """The batch and the online (fixed-lag, the camera kept in the window) solution of the same problem, built here
    with plain GTSAM."""
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    graph.add(gtsam.PriorFactorPose3(C(0), outside.W_T_C, gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    values.insert(C(0), outside.W_T_C)
    params = gtsam.ISAM2Params()  # the online tracker's documented settings: a 5 s window, the camera kept
    params.setRelinearizeThreshold(1e-3)
    params.relinearizeSkip = 1
    isam = gtsam.IncrementalFixedLagSmoother(5.0, params)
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
        isam.update(g, v, {X(k): t, C(0): t})
        online.append(isam.calculateEstimatePose3(X(k)))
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
    return data, result, tmp / "clean"


def test_header_frame_covariances_give_consistent_estimates(clean):
    from manipgraph.io import tum

    data, result, _ = clean
    lo, hi = _band(N)
    for name, poses in (("online", result.online), ("smoothed", result.smoothed)):
        covs = np.load(result.out / f"{name}_cov.npz")["covariance"]
        nees = _nees(data.truth, poses, covs)
        assert lo < nees < hi, (name, nees, (lo, hi))
    assert np.allclose(tum.read_trajectory(result.out / "ground_truth.tum")[0], data.stamps)


def test_track_equals_an_independent_gtsam_chain(clean):
    data, result, _ = clean
    online, batch = _chain(data)
    assert result.errors["smoothed"]["ate_m"] == pytest.approx(ate(data.truth, batch), abs=1e-6, rel=0)
    assert result.errors["online"]["ate_m"] == pytest.approx(ate(data.truth, online), abs=1e-6, rel=0)
    assert result.errors["smoothed"]["ate_m"] < 0.9 * result.errors["online"]["ate_m"]  # smoothing helps


BURST = tuple(range(120, 130))  # 5 % of the steps, one burst of 20 cm detections


def _inlier_ate(truth, poses, skip=BURST) -> float:
    keep = [k for k in range(len(truth)) if k not in skip]
    return ate([truth[k] for k in keep], [poses[k] for k in keep])


def test_the_default_gate_rejects_a_burst_and_leaves_clean_data_untouched(clean, tmp_path):
    data, result, path = clean
    no_gate = rig_file.parse(outside.rig_data(cameras=[{"name": "camera", "topic": outside.DETECTION,
                                                         "frame": outside.CAMERA, "gate": None}]))
    assert result.rejected == []  # clean: nothing rejected ...
    ungated = track(path, no_gate, tmp_path / "ungated")
    assert all(a.equals(b, 0.0) for a, b in zip(result.smoothed, ungated.smoothed))  # ... and the same estimate
    burst = outside.write(tmp_path / "burst", N, seed=3, outliers=BURST)
    gated = track(tmp_path / "burst", rig_file.parse(outside.rig_data()), tmp_path / "out")
    assert sorted(int(r.split(":")[0].split()[1]) for r in gated.rejected) == list(BURST)  # every outlier, no other
    report = json.loads((tmp_path / "out" / "report.json").read_text())
    assert report["rejected"] == gated.rejected and len(report["rejected"]) == len(BURST)
    for name in ("online", "smoothed"):
        clean_ate = _inlier_ate(data.truth, getattr(result, name))
        assert _inlier_ate(burst.truth, getattr(gated, name)) < 1.1 * clean_ate, name
    _, plain = _chain(burst, keep=lambda k: k not in BURST)  # the chain without the outliers, built here
    assert _inlier_ate(burst.truth, gated.smoothed) == pytest.approx(_inlier_ate(burst.truth, plain), abs=1e-6)
    blind = track(tmp_path / "burst", no_gate, tmp_path / "blind")  # without the gate the burst drags the track
    at_burst = lambda r: max(position_error(burst.truth[k], r.smoothed[k]) for k in BURST)  # noqa: E731
    assert blind.rejected == [] and at_burst(blind) > 0.1 and at_burst(gated) < 0.03


def test_truth_on_its_own_grid_and_arrival_order_logging_give_the_header_stamp_table(tmp_path):
    """Ground truth at 10 Hz on its own grid, detections jittered by ±5 ms: the truth is interpolated at each
    detection's stamp; the same messages logged 30 ms late (arrival order) give the same error table."""
    rig = rig_file.parse(outside.rig_data())
    data = outside.write(tmp_path / "stamped", N, seed=5, truth_grid=True, jitter=0.005)
    outside.write(tmp_path / "arrival", N, seed=5, truth_grid=True, jitter=0.005, latency=0.03)
    stamped = track(tmp_path / "stamped", rig, tmp_path / "s")
    arrival = track(tmp_path / "arrival", rig, tmp_path / "a")
    assert stamped.stamps == pytest.approx(data.stamps, abs=1e-9, rel=0)  # the detections' stamps, every one
    assert stamped.truth_steps == list(range(N)) and not stamped.skipped
    assert arrival.errors == stamped.errors and arrival.stamps == stamped.stamps
    for name, poses in (("online", stamped.online), ("smoothed", stamped.smoothed)):
        assert stamped.errors[name]["ate_m"] == pytest.approx(ate(data.truth, poses), abs=1e-9, rel=0)
    strict = rig.model_copy(update={"reorder_window": 0.0})  # without the buffer: refused, as before
    with pytest.raises(MeasurementError, match=r"is older than the previous one.*reorder_window"):
        track(tmp_path / "arrival", strict, tmp_path / "strict")


def test_truth_beyond_its_tolerance_is_refused_or_listed(tmp_path):
    outside.write(tmp_path / "b", 20, seed=1, truth_grid=True, jitter=0.005)
    tight = outside.rig_data(ground_truth_tolerance=0.0975)  # samples 0.1 s apart: a step > 2.5 ms off the grid
    with pytest.raises(MeasurementError, match=r"no true pose on /ground_truth/object.*ground_truth_tolerance 0.0975"):
        track(tmp_path / "b", rig_file.parse(tight), tmp_path / "o")
    lenient = rig_file.parse({**tight, "policy": {"missing_truth": "skip"}})
    result = track(tmp_path / "b", lenient, tmp_path / "o2")
    missing = [s for s in result.skipped if "no true pose" in s]
    assert len(missing) + len(result.truth_steps) == len(result.stamps) == 20 and missing and result.truth_steps
    report = json.loads((tmp_path / "o2" / "report.json").read_text())
    assert report["errors_over_steps"] == len(result.truth_steps)


@pytest.mark.parametrize("storage", ["sqlite3", "mcap"])
def test_a_cut_bag_is_one_line_or_tracked_as_far_as_it_reads(tmp_path, storage, capsys, monkeypatch):
    import sys

    from manipgraph.cli import main

    outside.write(tmp_path / "b", 100, seed=2, storage=storage)
    (file,) = [f for f in (tmp_path / "b").iterdir() if f.suffix in (".db3", ".mcap")]
    with open(file, "r+b") as f:
        f.truncate(int(file.stat().st_size * 0.6))
    rig_path = tmp_path / "rig.yaml"
    rig_path.write_text(yaml.safe_dump(outside.rig_data()))
    monkeypatch.setattr(sys, "argv", ["manipgraph", "track", str(tmp_path / "b"), "--rig", str(rig_path),
                                      "--out", str(tmp_path / "o")])
    with pytest.raises(SystemExit) as exit_:
        main()
    err = capsys.readouterr().err
    assert exit_.value.code == 1 and err.strip().count("\n") == 0 and "Traceback" not in err
    assert re.search(rf"bag {re.escape(str(tmp_path / 'b'))}: damaged \(.*\); \d+ messages readable, to log time "
                     r"\d+\.\d+ s", err), err
    rig = rig_file.parse({**outside.rig_data(), "policy": {"damaged": "skip", "missing_truth": "skip"}})
    partial = track(tmp_path / "b", rig, tmp_path / "p")
    assert 20 < len(partial.stamps) < 100 and any("damaged" in s for s in partial.skipped)
    full = track(outside.write(tmp_path / "whole", 100, seed=2, storage=storage) and tmp_path / "whole", rig,
                 tmp_path / "w")
    n = len(partial.stamps)
    assert partial.stamps == full.stamps[:n]  # what was read is the recording's beginning
