"""Kinematics of the Panda (pybullet's URDF, tool ``panda_grasptarget``) against Pinocchio in the same process.

Rows (one thread each — torch set to one for the run —, the same configurations; times are medians of blocks
of calls, the single-configuration rows also give the fastest block of each, ``best_us`` and
``baseline_best_us``: on a loaded machine the medians measure the other processes):

* single-configuration FK — ``RobotModel.fk`` (a ``gtsam.Pose3``) and ``fk_matrices`` of one configuration (a
  4×4 array) against Pinocchio's ``forwardKinematics`` + ``updateFramePlacement``; each row holds the largest
  difference from Pinocchio's float64 placement over the configurations (``max_abs_difference``);
* single-configuration Jacobian — ``RobotModel.jacobian`` (Pose3 and body Jacobian) and ``jacobian_batch`` of
  one configuration (4×4 and Jacobian arrays) against Pinocchio's ``computeFrameJacobian`` (``LOCAL``), with
  the largest difference between the two Jacobians (the mimic finger's column folded into its driver's, the
  rows in GTSAM's [ω; v] order);
* batched FK and Jacobians over 10,000 configurations — poses/s of one ``fk_matrices`` / ``jacobian_batch`` call
  on each backend against a Python loop of Pinocchio calls;
* the kinematic calibration factor's linearisation (one joint reading, one step of a tracker) on the compiled
  backend against the same factor on the torch backend;
* batch sizes 1, 100, 10,000 as Pose3 objects and raw 4×4 matrices against a loop of single ``fk`` calls.

``ratio`` > 1: better than the baseline.
"""

from __future__ import annotations

import time

import gtsam
import numpy as np
import pinocchio as pin
import torch

from benchmarks._timing import block_times, median_time, row
from manipgraph.factors.kinematic import kinematic_calibration_factor
from manipgraph.robots.assets import PANDA_TOOL, PANDA_URDF, panda
from manipgraph.robots.model import RobotModel

BATCH_SIZES = (1, 100, 10_000)
LOOP_CALLS = 200  # single calls timed for the baseline rate
CONFIGURATIONS = 10_000  # the batched rows and the Pinocchio loop
US = 1e6


class _Pinocchio:
    """Pinocchio's model of the same URDF, fed the actuated joints through the model's mimic map."""

    def __init__(self, robot: RobotModel):
        self.model = pin.buildModelFromUrdf(str(PANDA_URDF))
        self.data = self.model.createData()
        self.frame = self.model.getFrameId(PANDA_TOOL)
        self.names = list(self.model.names)[1:]
        self.robot = robot

    def q(self, q: np.ndarray) -> np.ndarray:
        values = self.robot.all_joint_values(q, check_limits=False)
        return np.array([values[n][0] for n in self.names])

    def fk(self, qp: np.ndarray) -> pin.SE3:
        pin.forwardKinematics(self.model, self.data, qp)
        return pin.updateFramePlacement(self.model, self.data, self.frame)

    def jacobian(self, qp: np.ndarray) -> np.ndarray:
        return pin.computeFrameJacobian(self.model, self.data, qp, self.frame, pin.LOCAL)

    def body_jacobian(self, qp: np.ndarray) -> np.ndarray:
        """GTSAM's [ω; v] rows, one column per actuated joint."""
        J = self.jacobian(qp)
        columns = [self.robot._pk_joints.index(n) for n in self.names]  # noqa: SLF001 (the mimic map's order)
        return np.vstack([J[3:], J[:3]]) @ self.robot.mimic_map[columns]


def run(quick: bool = False) -> list[dict]:
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread each, as Pinocchio and the compiled loops
    try:
        return _rows(quick)
    finally:
        torch.set_num_threads(threads)


def _rows(quick: bool) -> list[dict]:
    robot, torch_robot = panda(), RobotModel.from_urdf(PANDA_URDF, tool_link=PANDA_TOOL, backend="torch")
    reference = _Pinocchio(robot)
    rng = np.random.default_rng(0)
    n_configs = 100 if quick else CONFIGURATIONS
    Q = np.stack([robot.random_configuration(rng) for _ in range(n_configs)])
    QP = np.stack([reference.q(q) for q in Q])
    repeats, inner = (3, 20) if quick else (15, 500)
    q, qp = Q[0], QP[0]
    rows = []

    def single(name: str, fn, baseline: str, baseline_fn, difference: float) -> dict:
        ours, theirs = US * block_times(fn, repeats, inner), US * block_times(baseline_fn, repeats, inner)
        return {**row(name, float(np.median(ours)), "us", baseline, float(np.median(theirs)), lower_is_better=True),
                "best_us": float(ours.min()), "baseline_best_us": float(theirs.min()),
                "max_abs_difference": float(difference)}

    fk_diff = max(np.abs(robot.fk_matrices(Q[k])[0] - reference.fk(QP[k]).homogeneous).max() for k in range(20))
    pin_fk = "pinocchio forwardKinematics + updateFramePlacement"
    rows.append(single("robots.fk single panda Pose3", lambda: robot.fk(q), pin_fk, lambda: reference.fk(qp), fk_diff))
    rows.append(single("robots.fk single panda 4x4", lambda: robot.fk_matrices(q), pin_fk, lambda: reference.fk(qp),
                       fk_diff))
    J_diff = max(np.abs(robot.jacobian(Q[k])[1] - reference.body_jacobian(QP[k])).max() for k in range(20))
    rows.append(single("robots.jacobian single panda (Pose3, J)", lambda: robot.jacobian(q),
                       "pinocchio computeFrameJacobian (LOCAL)", lambda: reference.jacobian(qp), J_diff))
    rows.append(single("robots.jacobian single panda (4x4, J)", lambda: robot.jacobian_batch(q),
                       "pinocchio computeFrameJacobian (LOCAL)", lambda: reference.jacobian(qp), J_diff))

    t0 = time.perf_counter()
    for x in QP:
        reference.fk(x)
    pin_fk_rate = n_configs / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for x in QP:
        reference.jacobian(x)
    pin_j_rate = n_configs / (time.perf_counter() - t0)
    for name, model in (("compiled", robot), ("torch", torch_robot)):
        model.jacobian_batch(Q[:10])  # warm-up (torch kernels, first large allocation)
        rate = n_configs / median_time(lambda m=model: m.fk_matrices(Q), 3)
        rows.append(row(f"robots.fk batch {n_configs} panda 4x4, {name}", rate, "poses/s",
                        "loop of pinocchio FK calls", pin_fk_rate, lower_is_better=False))
        rate = n_configs / median_time(lambda m=model: m.jacobian_batch(Q), 3)
        rows.append(row(f"robots.jacobian batch {n_configs} panda, {name}", rate, "Jacobians/s",
                        "loop of pinocchio computeFrameJacobian calls", pin_j_rate, lower_is_better=False))

    values = gtsam.Values()
    G, base, offsets = 0, 1, 2
    values.insert(G, robot.fk(q))
    values.insert(base, gtsam.Pose3())
    values.insert(offsets, np.zeros(robot.n_joints))
    per_model = {}
    for name, model in (("compiled", robot), ("torch", torch_robot)):
        factor = kinematic_calibration_factor(G, base, offsets, model, q, np.full(robot.n_joints, 1e-3)).factor
        per_model[name] = US * median_time(lambda f=factor: f.linearize(values), repeats, max(1, inner // 10))
    rows.append(row("factors.kinematic calibration linearize (one reading)", per_model["compiled"], "us",
                    "the same factor on the torch backend", per_model["torch"], lower_is_better=True))

    sizes, loop_calls = ((1, 100), 20) if quick else (BATCH_SIZES, LOOP_CALLS)
    t0 = time.perf_counter()
    for x in Q[:loop_calls]:
        robot.fk(x)
    loop_rate = loop_calls / (time.perf_counter() - t0)
    for label, batched in (("Pose3", robot.fk_batch), ("4x4", robot.fk_matrices)):
        for n in sizes:
            rate = n / median_time(lambda b=batched, n=n: b(Q[:n]), 3, max(1, 1000 // n))
            rows.append(row(f"robots.fk batch {n} panda {label}", rate, "poses/s", "loop of single fk() calls",
                            loop_rate, lower_is_better=False))
    return rows
