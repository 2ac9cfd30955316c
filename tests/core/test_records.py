"""Every record rejects bad input at construction, naming the field."""

import gtsam
import numpy as np
import pytest

from manipgraph import records as R
from manipgraph.errors import MeasurementError


def _beams(**over):
    kw = dict(origin_S=np.zeros((2, 3)), direction_S=[[0, 0, 1.0], [1.0, 0, 0]], range=[0.03, 0.05],
              sigma=0.001, max_range=0.1)
    kw.update(over)
    return R.ProximityBeams(**kw)


def test_valid_records_are_read_only_copies():
    p = np.array([[0.0, 0.0, 0.01], [0.01, 0.0, 0.01]])
    c = R.ContactPoints(p_S=p, sigma=1e-3)
    p[0, 0] = 5.0
    assert c.p_S[0, 0] == 0.0
    with pytest.raises(ValueError):
        c.p_S[0, 0] = 1.0


@pytest.mark.parametrize("build, field", [
    (lambda: R.ContactPoints(p_S=[[0, np.nan, 0]], sigma=1e-3), "p_S: contains NaN"),
    (lambda: R.ContactPoints(p_S=[0.0, 0.0, 0.01], sigma=1e-3), r"p_S: expected shape \(N, 3\)"),
    (lambda: R.ContactPoints(p_S=np.zeros((0, 3)), sigma=1e-3), "p_S: needs at least 1"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 12.0]], sigma=1e-3), "p_S: .*millimetres"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 0.01]], n_S=[[0, 0, 2.0]], sigma=1e-3), "n_S: directions must be unit"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 0.01]], sigma=0.0), "sigma: must be a finite number > 0"),
    (lambda: R.TactilePatch(p_S=np.zeros((2, 3)), sigma=1e-4), "p_S: needs at least 3"),
    (lambda: _beams(direction_S=[[0, 0, 0.0], [1.0, 0, 0]]), "direction_S: zero-length"),
    (lambda: _beams(direction_S=[[0, 0, 0.5], [1.0, 0, 0]]), "direction_S: directions must be unit"),
    (lambda: _beams(range=[-0.01, 0.05]), "range: negative range at index 0"),
    (lambda: _beams(range=[0.03]), r"range: expected shape \(2,\)"),
    (lambda: _beams(max_range=100.0), "max_range: .*millimetres"),
    (lambda: _beams(range=[0.03, 0.5], returned=[True, True]), "range: a returned reading exceeds max_range"),
    (lambda: R.PoseDetection(C_T_O=np.eye(4), covariance=np.eye(6)), "C_T_O: expected a gtsam.Pose3"),
    (lambda: R.PoseDetection(C_T_O=gtsam.Pose3(gtsam.Rot3(), [0, 0, 500.0]), covariance=np.eye(6)), "C_T_O.translation: .*millimetres"),
    (lambda: R.PoseDetection(C_T_O=gtsam.Pose3(), covariance=np.zeros((6, 6))), "covariance: covariance must be positive definite"),
    (lambda: R.PoseDetection(C_T_O=gtsam.Pose3(), covariance=np.eye(3)), r"covariance: expected shape \(6, 6\)"),
    (lambda: R.CentroidObservation(p_C=[0, 0, np.inf], covariance=np.eye(3)), "p_C: contains NaN or inf"),
    (lambda: R.SilhouetteRays(d_C=np.zeros((0, 3)), sigma=1e-3), "d_C: needs at least 1"),
    (lambda: R.SilhouetteMask(mask=np.zeros((4, 4), bool), K=np.eye(3)), "mask: no pixel is set"),
    (lambda: R.SilhouetteMask(mask=np.ones((4, 4)), K=np.eye(3)), "mask: expected a 2-D boolean"),
    (lambda: R.JointReading(names=("a", "b"), q=[0.0], sigma=0.01), r"q: expected shape \(2,\)"),
    (lambda: R.JointReading(names=("a", "a"), q=[0.0, 0.0], sigma=0.01), "names: duplicate"),
    (lambda: R.JointReading(names=("a",), q=[0.0], sigma=-1e-3), "sigma: every joint"),
    (lambda: R.Plane(n_W=[0, 0, 2.0], offset=0.0), "n_W: directions must be unit"),
    (lambda: R.TactileDepthImage(depth=-np.ones((4, 4)) * 1e-4, pixel_pitch=1e-4, max_depth=2e-3), "depth: indentation"),
    (lambda: R.TactileDepthImage(depth=np.zeros((4, 4)), pixel_pitch=0.1, max_depth=2e-3), "pixel_pitch: .*millimetres"),
    (lambda: R.TouchedCentroid(p_W=[0.1, 0.2], covariance=np.eye(3)), r"p_W: expected shape \(3,\)"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 0.01]], sigma=1e-3, stamp=-1.0), "stamp: timestamp"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 0.01]], sigma=1e-3, stamp="noon"), "stamp: expected a number, got 'noon'"),
    (lambda: R.ContactPoints(p_S=[[0, 0, 0.01]], sigma=None), "sigma: expected a number, got None"),
    (lambda: R.Plane(n_W=[0, 0, 1.0], offset="x"), "offset: expected a number"),
    (lambda: _beams(range=[30.0, 50.0]), "range: .*millimetres"),
])
def test_bad_input_is_rejected_with_the_field_named(build, field):
    with pytest.raises(MeasurementError, match=field):
        build()


def test_no_return_beams_are_free_space():
    b = _beams(range=[0.03, 0.1])
    assert b.returned.tolist() == [True, False]


def test_stamps_in_order():
    assert R.stamps_in_order([0.0, 0.1, 0.1, 0.3]).shape == (4,)
    with pytest.raises(MeasurementError, match="out of order at index 2"):
        R.stamps_in_order([0.0, 0.2, 0.1])
