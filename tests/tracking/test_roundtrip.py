"""Scenario trial → bag → ``manipgraph track`` gives the in-process scenario's estimate (same factors, same order).

Any frame, stamp, unit or covariance-order slip on the way through the bag moves the estimate far beyond 1e-9.
"""

import numpy as np
import pytest

from manipgraph import se3
from manipgraph.io import rig as rig_file
from manipgraph.scenarios.can import export, methods
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.tracking.pipeline import track

from .conftest import SEEDS

CONFIG = CanConfig()


def _scenario_estimate(seed: int, pads: int):
    return methods.graph(CONFIG, export.simulate(CONFIG, seed, pads)[1], pads=pads)


def _two_pad_rig(rig):
    data = rig.model_dump(mode="json", exclude_none=True)
    second = dict(data["tactile"][0], name="gelsight_1", topic="/gelsight_1/depth", pose_topic="/gelsight_1/pose")
    return rig_file.parse({**data, "tactile": [data["tactile"][0], second]})


@pytest.mark.parametrize("fmt, pads", [("ros2", 1), ("mcap", 2), ("ros1", 1)])
def test_tracked_bag_equals_the_scenario_run(fmt, pads, can_rig, tmp_path):
    seed = SEEDS[0]
    path = tmp_path / ("can.bag" if fmt == "ros1" else "can")
    export.export(CONFIG, [seed], path, fmt=fmt, pads=pads)
    result = track(path, can_rig if pads == 1 else _two_pad_rig(can_rig), tmp_path / "out")
    expected = _scenario_estimate(seed, pads)
    assert len(result.smoothed) == 1 and not result.skipped
    assert np.abs(se3.local(expected, result.smoothed[0])).max() < 1e-9
    # The ground truth comes back too, and the estimate is the scenario's quality, not a coincidence.
    assert np.abs(se3.local(export.simulate(CONFIG, seed)[0].W_T_O, result.truth[0])).max() < 1e-9


def test_every_step_of_a_recording_is_its_trial(can_tracked):
    """Steps are independent: step t of the 4-trial recording is trial t's scenario estimate."""
    for t, seed in enumerate(SEEDS):
        assert np.abs(se3.local(_scenario_estimate(seed, 1), can_tracked.smoothed[t])).max() < 1e-9
    assert np.allclose(can_tracked.stamps, [0.0, 0.1, 0.2, 0.3], atol=1e-9)


def test_written_files_hold_the_estimates(can_tracked):
    from manipgraph.io import tum

    stamps, poses = tum.read_trajectory(can_tracked.out / "smoothed.tum")
    assert np.allclose(stamps, can_tracked.stamps, atol=0)
    assert all(np.abs(se3.local(a, b)).max() < 1e-12 for a, b in zip(poses, can_tracked.smoothed))
    cov = np.load(can_tracked.out / "smoothed_cov.npz")
    assert cov["covariance"].shape == (4, 6, 6) and "[rx ry rz x y z]" in str(cov["frame"])
    assert np.all(np.linalg.eigvalsh(cov["covariance"]) > 0)


def test_smoothing_beats_the_image_alone_across_the_axis(can_tracked):
    """The touch refines the image estimate in x and y of the can frame (thesis Fig. 4.4: z and yaw are not)."""
    from manipgraph.metrics import per_axis_error

    trials = [export.simulate(CONFIG, s) for s in SEEDS]
    truth, image = [setup.W_T_O for setup, _ in trials], [obs.W_T_I for _, obs in trials]
    err = lambda poses: np.abs([per_axis_error(T, E)[:2] for T, E in zip(truth, poses)]).mean()  # noqa: E731
    assert err(can_tracked.smoothed) < 0.5 * err(image)


def _staggered(path, seed, offsets):
    """A can trial whose messages carry their own stamps: detection(s) at ``offsets``, the pad 4 ms later."""
    from manipgraph.io.bag import BagWriter
    from manipgraph.scenarios.can import world

    setup, obs = export.simulate(CONFIG, seed)
    step = methods.observation(CONFIG, obs, 1)
    touch = obs.touches[0]
    frame, depth_topic, pose_topic = export.pad_topics(0)
    with BagWriter(path) as bag:
        bag.transforms(export.WORLD_FRAME, {export.CAMERA_FRAME: world.W_T_C})
        for t in offsets:
            bag.pose_with_covariance(export.DETECTION, export.CAMERA_FRAME, t, step.detection.C_T_O,
                                     step.detection.covariance)
        bag.pose_with_covariance(pose_topic, export.WORLD_FRAME, 0.004, touch.W_T_S, step.touches[0].covariance)
        bag.depth_image(depth_topic, frame, 0.004, touch.image.depth)
        bag.pose(export.GROUND_TRUTH, export.WORLD_FRAME, 0.0, setup.W_T_O)
    return path


def test_step_window_gathers_sensors_stamped_apart(can_rig, tmp_path):

    seed = SEEDS[1]
    path = _staggered(tmp_path / "b", seed, [0.0])
    windowed = can_rig.model_copy(update={"step_window": 0.01})
    result = track(path, windowed, tmp_path / "w")
    assert np.abs(se3.local(_scenario_estimate(seed, 1), result.smoothed[0])).max() < 1e-9
    exact = track(path, can_rig, tmp_path / "e")  # exact stamps: the pad's readings join no detection
    assert len(exact.smoothed) == 1
    assert sum("no camera or cloud reading within step_window" in s for s in exact.skipped) == 2
    assert np.abs(se3.local(_scenario_estimate(seed, 1), exact.smoothed[0])).max() > 1e-6  # image only


def test_a_step_is_a_step_sensor_reading_and_the_pad_joins_the_nearest(can_rig, tmp_path):
    """Two detections 2 ms apart are two steps; the pad, 4 ms after the first, joins the second (2 ms)."""
    from manipgraph.errors import MeasurementError

    seed = SEEDS[1]
    windowed = can_rig.model_copy(update={"step_window": 0.01})
    path = _staggered(tmp_path / "c", seed, [0.0, 0.002])
    with pytest.raises(MeasurementError, match=r"step at 0.002000000 s: no true pose .* after its last"):
        track(path, windowed, tmp_path / "raise")
    lenient = windowed.model_copy(update={"policy": windowed.policy.model_copy(update={"missing_truth": "skip"})})
    result = track(path, lenient, tmp_path / "c_out")
    assert result.stamps == [0.0, 0.002] and result.truth_steps == [0]
    assert any("step at 0.002000000 s: no true pose" in s for s in result.skipped)
    assert np.abs(se3.local(_scenario_estimate(seed, 1), result.smoothed[1])).max() < 1e-9  # with the touch
    assert np.abs(se3.local(_scenario_estimate(seed, 1), result.smoothed[0])).max() > 1e-6  # image only
