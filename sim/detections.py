"""A recording of an object moving in front of a camera: noisy pose detections and the truth, any length.

The object drifts smoothly (a slow turn about z and a slow sway in x and y, the motion a
random-walk model expects to follow, which stays in front of the camera however long the
recording runs) in front of a fixed camera whose pose is on
``/tf_static``; at every step the camera publishes a detection ``C_T_O`` drawn
from its own covariance (``PoseWithCovarianceStamped`` in the camera frame) and
the truth ``W_T_O`` is published as ``PoseStamped``.  Cheap to draw at any
length (no rendering), it is the workload for long-recording benchmarks of the
reader and of ``manipgraph track`` (rig: :func:`rig_data`).
"""

from __future__ import annotations

from pathlib import Path

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.io.bag import BagWriter, Format

CAMERA, WORLD = "camera", "world"
DETECTION, GROUND_TRUTH = "/camera/detection", "/ground_truth/object"
W_T_C = se3.look_at(eye=[0.0, 0.0, 0.6], target=[0.5, 0.0, 0.0])
COVARIANCE = np.diag([0.03 ** 2] * 3 + [0.004 ** 2] * 3)  # rad², m² ([ω; v], object body frame)


SWAY_PERIOD = 60.0  # s: period of the sway in x and y


def trajectory(n_steps: int, dt: float) -> tuple[list[float], list[gtsam.Pose3]]:
    """(stamps, true poses ``W_T_O``): 0.2 rad/s about z; a sway of period :data:`SWAY_PERIOD` starting at
    2 cm/s along x and 1 cm/s along y (amplitudes 0.19 m and 0.095 m about (0.5, 0, 0) m)."""
    stamps = [k * dt for k in range(n_steps)]
    w = 2.0 * np.pi / SWAY_PERIOD
    return stamps, [se3.pose(gtsam.Rot3.Rz(0.2 * t).matrix(),
                             [0.5 + 0.02 / w * np.sin(w * t), 0.01 / w * np.sin(w * t), 0.0]) for t in stamps]


def write(path: str | Path, n_steps: int, *, dt: float = 0.1, seed: int = 0, fmt: Format = "ros2") -> Path:
    """Write the recording of ``n_steps`` steps ``dt`` seconds apart at ``path``."""
    rng = np.random.default_rng(seed)
    with BagWriter(path, fmt) as bag:
        bag.transforms(WORLD, {CAMERA: W_T_C})
        for t, W_T_O in zip(*trajectory(n_steps, dt)):
            bag.pose_with_covariance(DETECTION, CAMERA, t, se3.perturb(W_T_C.between(W_T_O), COVARIANCE, rng),
                                     COVARIANCE)
            bag.pose(GROUND_TRUTH, WORLD, t, W_T_O)
    return Path(path)


def rig_data(object_name: str = "rubiks_cube", **extra) -> dict:
    """The rig of such a recording (``extra``: further rig keys, e.g. ``motion``)."""
    return {"object": {"name": object_name}, "world_frame": WORLD, "ground_truth": GROUND_TRUTH,
            "cameras": [{"name": CAMERA, "topic": DETECTION, "frame": CAMERA}], **extra}
