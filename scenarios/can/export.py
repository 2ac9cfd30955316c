"""Can trials as a recording: the measurement stream and ground truth of each trial as standard ROS messages.

Trial ``i`` of the export is step ``i`` of the recording, stamped ``i · dt``:
the image detection ``C_T_O`` (``PoseWithCovarianceStamped`` in the head
camera's frame, eq. 4.4's covariance), per pad its proprioceptive pose ``W_T_S``
(``PoseWithCovarianceStamped`` in the world frame, eq. 4.5's covariance carried
to the pad frame) and its depth image (``Image``, 64FC1: the simulated depth map
bit for bit), and the true can pose (``PoseStamped``).  The camera's pose is on
``/tf_static``.  ``manipgraph track`` of the recording with
``examples/rigs/can.yaml`` builds the graph :func:`.methods.graph` solves, step
by step; for one trial it is the same estimate.

The pads' support errors must be independent (``second_sensor_error='independent'``):
a pad pose message carries one pad's own prior.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from pathlib import Path

from manipgraph.errors import ConfigError
from manipgraph.io.bag import BagWriter, Format
from manipgraph.scenarios import harness
from manipgraph.scenarios.can import methods, world
from manipgraph.scenarios.can.config import CanConfig

CAMERA_FRAME = "head_camera"
WORLD_FRAME = "world"
DETECTION = "/head_camera/detection"
GROUND_TRUTH = "/ground_truth/object"
DT = 0.1  # s between exported trials


def pad_topics(i: int) -> tuple[str, str, str]:
    """(frame, depth topic, pose topic) of pad ``i``."""
    return f"gelsight_{i}", f"/gelsight_{i}/depth", f"/gelsight_{i}/pose"


def export(config: CanConfig, seeds: Sequence[int], path: str | Path, *, fmt: Format = "ros2", pads: int = 1,
           progress: Callable[[int], None] | None = None) -> Path:
    """Write the trials of ``seeds`` (one step each) as a recording at ``path``; returns ``path``."""
    if pads == 2 and config.placement.second_sensor_error != "independent":
        raise ConfigError("placement.second_sensor_error: export needs 'independent' (each pad's own prior)")
    if pads not in (1, 2):
        raise ConfigError(f"pads: 1 or 2, got {pads}")
    with BagWriter(path, fmt) as bag:
        bag.transforms(WORLD_FRAME, {CAMERA_FRAME: world.W_T_C})
        for t, seed in enumerate(seeds):
            write_trial(bag, config, *simulate(config, seed, pads), t * DT)
            if progress is not None:
                progress(t + 1)
    return Path(path)


def simulate(config: CanConfig, seed: int, pads: int = 1) -> tuple[world.Setup, world.Observations]:
    """Trial ``seed``'s draw and what its ``pads`` pads and the camera measure (as the scenario's trial has it)."""
    trial = harness.Trial(config, seed)
    setup = world.draw(config, trial)
    return setup, world.observe(config, setup, trial, h=setup.h, pads=pads)


def write_trial(bag: BagWriter, config: CanConfig, setup: world.Setup, obs: world.Observations, stamp: float) -> None:
    """One trial's messages at ``stamp`` (the camera's /tf_static is written once, by :func:`export`)."""
    step = methods.observation(config, obs, len(obs.touches), stamp)
    bag.pose_with_covariance(DETECTION, CAMERA_FRAME, stamp, step.detection.C_T_O, step.detection.covariance)
    for i, touch in enumerate(obs.touches):
        frame, depth_topic, pose_topic = pad_topics(i)
        bag.pose_with_covariance(pose_topic, WORLD_FRAME, stamp, touch.W_T_S,
                                 methods.sensor_covariance(config, obs.W_T_I, touch.W_T_S))
        bag.depth_image(depth_topic, frame, stamp, touch.image.depth)
    bag.pose(GROUND_TRUTH, WORLD_FRAME, stamp, setup.W_T_O)
