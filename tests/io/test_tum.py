"""TUM trajectories round-trip exactly; covariances keep their frame note; bad files are MeasurementErrors."""

import numpy as np
import pytest

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.io import tum


def test_trajectory_round_trip_is_exact(tmp_path, rng):
    poses = [se3.random_pose(rng) for _ in range(20)]
    stamps = np.sort(rng.uniform(0, 100, 20))
    path = tum.write_trajectory(tmp_path / "a.tum", stamps, poses, frame="world")
    t, back = tum.read_trajectory(path)
    assert np.array_equal(t, stamps)
    assert max(np.abs(se3.local(a, b)).max() for a, b in zip(poses, back)) < 1e-15
    assert path.read_text().startswith("# frame: world")
    assert not list(tmp_path.glob("*.partial"))


def test_covariances_file(tmp_path, rng):
    A = rng.normal(size=(3, 6, 6))
    cov = A @ A.transpose(0, 2, 1)
    tum.write_covariances(tmp_path / "c.npz", [0.0, 1.0, 2.0], cov, frame="world")
    data = np.load(tmp_path / "c.npz")
    assert np.array_equal(data["covariance"], cov) and "world_T_body" in str(data["frame"])


def test_bad_files(tmp_path, rng):
    with pytest.raises(MeasurementError, match="out of order"):
        tum.write_trajectory(tmp_path / "b.tum", [1.0, 0.0], [se3.random_pose(rng)] * 2, frame="world")
    (tmp_path / "c.tum").write_text("0 1 2 3\n")
    with pytest.raises(MeasurementError, match="8 columns"):
        tum.read_trajectory(tmp_path / "c.tum")
