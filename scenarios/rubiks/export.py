"""A Rubik's-cube trial as a recording: ``graph_online``'s closed-loop run as standard ROS messages.

The trial is run once with ``graph_online`` (its estimates command the free
gripper, as in the scenario); every input the tracker gets is written as it
gets it, at event ``k`` stamped ``k`` seconds:

=============================  ==============================================  ============================
when                           message                                         topic
=============================  ==============================================  ============================
0 s                            each arm's calibrated base ``W_T_B`` with its   ``/ARM_arm/base_calibration``
                               covariance (``PoseWithCovarianceStamped``)
0.5 s (pick-up)                ``String`` ``pickup ARM``; the planned in-hand  ``/grasp/events``,
                               pose ``G_T_O`` (``PoseStamped``, frame           ``/grasp/planned``
                               ``ARM_gripper``)
k s (holder at home)           ``String`` ``home ARM``; ``JointState``          ``/ARM_arm/joint_states``
k + 0.1 s (scan)               ``String`` ``scan ARM``; ``JointState`` of the
                               scanning arm; the ToF frame at the first reading
                               on ``/tf``
k + 0.1 + (i+1)·Δ s            ``/tf`` ``ARM_gripper → ARM_tof`` (the reading's  ``/tf``, ``/ARM_gripper/tof``
(reading i of the sweep)       beam from the read finger angle) and ``Range``
                               (+inf: no return)
k + 0.8 s (grasp)              ``String`` ``turn`` or ``transfer ARM``; for a
                               transfer the taker's ``JointState`` and the
                               planned ``G_T_O``
k s (with the home reading)    the true cube pose ``W_T_O`` (``PoseStamped``)   ``/ground_truth/cube``
=============================  ==============================================  ============================

with Δ = min(1/30 s, 0.6 s / readings) (the thesis's ToF runs at 30 Hz).  ``manipgraph
track`` of the recording with ``examples/rigs/rubiks.yaml`` (:func:`rig_data` of the
default config) replays the events into the same
:class:`~manipgraph.tracking.grasps.GraspTracker`: the same factors in the same order.
``sensor_msgs/Range`` carries float32, so the ToF readings are rounded to float32
on the way; :func:`export` returns the in-process estimates to compare with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import gtsam
import numpy as np

from manipgraph.io.bag import BagWriter, Format
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.control import cell_arm
from manipgraph.scenarios.rubiks.frames import G_T_H, cube_model
from manipgraph.scenarios.rubiks.fsm import Transfer, Turn
from manipgraph.scenarios.rubiks.methods import ARM_INDEX, EVENTS, PLANNED, GraphTracker, base_covariance, grasp_spec
from manipgraph.scenarios.rubiks.sensing import Sweep

WORLD_FRAME = "world"
GROUND_TRUTH = "/ground_truth/cube"
PICKUP_AT, SCAN_AT, GRASP_AT, SWEEP = 0.5, 0.1, 0.8, 0.6  # s: offsets within an event's second


def joints_topic(arm: str) -> str:
    return f"/{arm}_arm/joint_states"


def base_topic(arm: str) -> str:
    return f"/{arm}_arm/base_calibration"


def gripper_frame(arm: str) -> str:
    return f"{arm}_gripper"


def tof(arm: str) -> tuple[str, str]:
    """(frame, topic) of ``arm``'s fingertip ToF sensor."""
    return f"{arm}_tof", f"/{arm}_gripper/tof"


def rig_data(config: RubiksConfig) -> dict:
    """The rig of a recording of ``config``'s trials (``examples/rigs/rubiks.yaml`` is that of the defaults)."""
    e = config.errors
    spec = grasp_spec(config).model_dump(mode="json")
    return {
        "object": {"name": cube_model().name},
        "world_frame": WORLD_FRAME,
        "robot": {"model": "rubiks_cell"},
        "arms": [{"name": arm, "joints": f"{arm}_arm", "base_topic": base_topic(arm),
                  "gripper_frame": gripper_frame(arm), "tof": f"{arm}_tof"} for arm in ARM_INDEX],
        "joints": [{"name": f"{arm}_arm", "topic": joints_topic(arm), "sigma": e.encoder_sigma} for arm in ARM_INDEX],
        "ranges": [{"name": f"{arm}_tof", "topic": tof(arm)[1], "frame": tof(arm)[0], "mount_frame": gripper_frame(arm),
                    "sigma": e.tof_sigma} for arm in ARM_INDEX],
        "grasps": spec,
        "ground_truth": GROUND_TRUTH,
        "estimator": config.estimator.model_dump(mode="json"),
    }


@dataclass
class Exported:
    """What :func:`export` wrote and what the scenario estimated in process: per scan its stamp, the online
    estimate ``W_T_O`` right after it, the batch estimate (``graph_batch``) of the same variable and the truth."""

    path: Path
    stamps: list[float] = field(default_factory=list)
    online: list[gtsam.Pose3] = field(default_factory=list)
    smoothed: list[gtsam.Pose3] = field(default_factory=list)
    truth: list[gtsam.Pose3] = field(default_factory=list)
    solved: bool = False


class _Recorder:
    """``graph_online`` whose every input is also written to the bag (see the module docstring)."""

    def __init__(self, config: RubiksConfig, bag: BagWriter, out: Exported):
        self.inner, self.bag, self.out = GraphTracker(config), bag, out
        self.name = self.inner.name
        self.holder = "left"

    def __getattr__(self, name):  # the answers (W_T_B, W_T_O, H_T_O, covariance, used_beams, step_ms, …)
        return getattr(self.inner, name)

    def _joints(self, arm: str, stamp: float, q: np.ndarray) -> None:
        self.bag.joints(joints_topic(arm), stamp, cell_arm(arm).arm.joint_names, q)

    def _planned(self, arm: str, stamp: float, O_T_H_nominal: gtsam.Pose3) -> None:
        self.bag.pose(PLANNED, gripper_frame(arm), stamp, G_T_H.compose(O_T_H_nominal.inverse()))

    def start(self, holder, O_T_H_nominal) -> None:
        for arm in ARM_INDEX:
            self.bag.pose_with_covariance(base_topic(arm), WORLD_FRAME, 0.0, cell_arm(arm).W_T_B,
                                          base_covariance(arm, self.inner.config))
        self.bag.event(EVENTS, PICKUP_AT, f"pickup {holder}")
        self._planned(holder, PICKUP_AT, O_T_H_nominal)
        self.holder = holder
        self.inner.start(holder, O_T_H_nominal)

    def at_home(self, event: int, q_holder) -> None:
        self.bag.event(EVENTS, float(event), f"home {self.holder}")
        self._joints(self.holder, float(event), q_holder)
        self.inner.at_home(event, q_holder)

    def scan(self, event: int, sweep: Sweep) -> None:
        t0 = event + SCAN_AT
        self.bag.event(EVENTS, t0, f"scan {sweep.arm}")
        self._joints(sweep.arm, t0, sweep.q_arm_read)
        frame, topic = tof(sweep.arm)
        b = sweep.beams
        dt = min(1.0 / 30.0, SWEEP / len(b.range))
        for i in range(len(b.range)):
            G_T_S = _beam_frame(b.origin_S[i], b.direction_S[i])
            if i == 0:
                self.bag.transforms(gripper_frame(sweep.arm), {frame: G_T_S}, t0, static=False)
            stamp = t0 + (i + 1) * dt
            self.bag.transforms(gripper_frame(sweep.arm), {frame: G_T_S}, stamp, static=False)
            self.bag.range(topic, frame, stamp, float(b.range[i]) if b.returned[i] else np.inf, b.max_range)
        self.inner.scan(event, sweep)
        self.out.stamps.append(t0)
        self.out.online.append(self.inner.W_T_O())

    def grasped(self, event: int, step: Transfer | Turn, q_read, O_T_H_nominal) -> None:
        stamp = event + GRASP_AT
        if isinstance(step, Turn):
            self.bag.event(EVENTS, stamp, "turn")
        else:
            self.bag.event(EVENTS, stamp, f"transfer {step.taker}")
            self._joints(step.taker, stamp, q_read)
            self._planned(step.taker, stamp, O_T_H_nominal)
            self.holder = step.taker
        self.inner.grasped(event, step, q_read, O_T_H_nominal)

    def finish(self) -> None:
        self.inner.finish()

    def truth(self, event: int, W_T_O: gtsam.Pose3) -> None:
        """The true cube pose of ``event`` (held at home until the grasp), stamped as the home reading."""
        self.bag.pose(GROUND_TRUTH, WORLD_FRAME, float(event), W_T_O)
        self.out.truth.append(W_T_O)


def _beam_frame(origin: np.ndarray, direction: np.ndarray) -> gtsam.Pose3:
    """A sensor frame at ``origin`` whose +z is the unit ``direction`` (a ToF beam; the roll is immaterial)."""
    z = np.asarray(direction, dtype=float)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    return gtsam.Pose3(gtsam.Rot3(np.column_stack([x, np.cross(z, x), z])), np.asarray(origin, dtype=float))


def export(config: RubiksConfig, seed: int, path: str | Path, *, fmt: Format = "ros2") -> Exported:
    """Run trial ``seed`` with ``graph_online`` and write its inputs as a recording at ``path``.

    Only ``graph.scan='every_regrasp'`` runs are exported: with 'info' the tracker also decides from its own
    covariance when to update and whether to sweep, which a recording of measurements does not carry."""
    from manipgraph.errors import ConfigError
    from manipgraph.scenarios.rubiks.scenario import simulate, trial_moves

    if config.graph.scan != "every_regrasp":
        raise ConfigError(f"graph.scan: export records 'every_regrasp' runs, got {config.graph.scan!r} (the 'info' "
                          "tracker's update and sweep decisions are its own, not measurements)")

    out = Exported(Path(path))
    trial = harness.Trial(config, seed)
    with BagWriter(path, fmt) as bag:
        recorder = _Recorder(config, bag, out)
        record, _ = simulate(trial, trial_moves(trial), recorder, truth=recorder.truth)
    batch = recorder.inner.core.smooth()
    out.smoothed = [batch.pose(x) for _, (x, _) in sorted(recorder.inner.event_keys.items())][: len(out.online)]
    out.solved = bool(record["solved"])
    return out
