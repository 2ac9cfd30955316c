"""A user's own rig, built by hand: no estimate that its own report does not flag is inconsistent.

The rig of docs/own-robot.md, simulated here without GraspScene: pybullet's xArm6 with its gripper (mimic
joints) holds a 40 × 30 × 20 mm box between two 4-point contact pads (σ 0.3 mm) on its fingers; at each of
five arm poses the joints are read (2 mrad), and a camera whose extrinsic is a variable known to ~2 cm / 3°
detects the box (5 mm, 3°).  The object's variable starts either from the planned grasp or from the camera's
guess (which through the extrinsic is centimetres off along the faces the pads slide on), with and without
contact normals.  Online (after each step, no ``refine()``) and batch, every in-hand estimate whose NEES is
beyond χ²₆'s 99.9 % point must come with a warning in its report — the quiet failure the report exists to
prevent — and from the camera's guess without normals the estimates are inconsistent (so the check is not
vacuous).
"""

from pathlib import Path

import gtsam
import numpy as np
import pybullet_data
import pytest
from gtsam.symbol_shorthand import C, G, X
from scipy.stats import chi2

import manipgraph as mg
from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import ContactSensor, Mount

BOUND = chi2.ppf(0.999, 6)
SIGMA_Q, COV_VISION, SIGMA_CONTACT = np.full(7, 2e-3), np.diag([0.05**2] * 3 + [0.005**2] * 3), 3e-4
EXTRINSIC_SIGMAS = np.r_[np.full(3, 0.05), np.full(3, 0.02)]
Q_HOME = np.array([0.0, -0.3, -0.8, 0.0, 1.1, 0.0, 0.59])
FACE = np.array([[x, 0.015, z] for x in (-0.006, 0.006) for z in (-0.004, 0.004)])  # pad contacts on the +y face


@pytest.fixture(scope="module")
def rig():
    robot = RobotModel.from_urdf(Path(pybullet_data.getDataPath()) / "xarm" / "xarm6_with_gripper.urdf",
                                 tool_link="xarm_gripper_base_link")
    inward = {"left": np.column_stack([[1, 0, 0], [0, 0, 1], [0, -1, 0]]),
              "right": np.column_stack([[1, 0, 0], [0, 0, -1], [0, 1, 0]])}
    pads = {side: Mount(side, ContactSensor(0.015, 0.02), robot, f"{side}_finger",
                        mg.se3.pose(R, [0.0, -0.026 if side == "left" else 0.026, 0.045])) for side, R in inward.items()}
    return robot, pads, mg.se3.pose(t=[0.0, 0.0, 0.158]), mg.objects.Box([0.04, 0.03, 0.02])


def sequence(rig, seed: int, start: str, normals: bool, steps: int = 5):
    """[(online NEES, warned)] per step and (batch NEES, warned) of the last in-hand pose."""
    robot, pads, tcp, box = rig
    rng = np.random.default_rng(seed)
    # the grasp: off the plan by up to a few mm and degrees along the face, the pads well inside it
    G_T_O = mg.se3.expmap(np.r_[rng.normal(0, 0.02, 3) * [1, 0, 1], rng.normal(0, 1.5e-3, 3) * [1, 0, 1]])
    W_T_C = mg.se3.look_at(eye=[0.9, 0.6, 0.7], target=[0.35, 0.0, 0.3])
    W_T_C_guess = mg.se3.perturb(W_T_C, np.diag(EXTRINSIC_SIGMAS ** 2), rng)
    tracker, graph, online = mg.estimators.IncrementalTracker(), mg.Graph(box), []
    for t in range(steps):
        q = Q_HOME + np.r_[rng.uniform(-0.3, 0.3, 6), 0.0]
        q_meas = q + rng.normal(0.0, SIGMA_Q)
        W_T_O = robot.fk(q).compose(tcp).compose(G_T_O)
        detection = mg.records.PoseDetection(C_T_O=mg.se3.perturb(W_T_C.between(W_T_O), COV_VISION, rng),
                                             covariance=COV_VISION)
        factors = [mg.factors.kinematic_pose_factor(G(t), robot, q_meas, SIGMA_Q, tcp=tcp),
                   mg.factors.vision_pose(C(0), X(t), detection)]
        for side, sign in (("left", 1.0), ("right", -1.0)):
            G_T_S = pads[side].G_T_S(q, tcp=tcp)
            p_S = G_T_S.inverse().transformFrom(G_T_O.transformFrom((FACE * [1, sign, 1]).T)).T
            n_S = np.tile(G_T_S.rotation().unrotate(G_T_O.rotation().rotate(np.array([0.0, sign, 0.0]))), (4, 1))
            contacts = mg.records.ContactPoints(p_S=p_S + rng.normal(0.0, SIGMA_CONTACT, p_S.shape),
                                                sigma=SIGMA_CONTACT, n_S=n_S if normals else None)
            factors.append(mg.factors.tactile_contact(G(t), X(t), contacts, box, mount=pads[side].G_T_S(q_meas, tcp=tcp),
                                                      sigma_normal=0.02 if normals else None))
        W_T_G = robot.fk(q_meas).compose(tcp)
        values = {G(t): W_T_G, X(t): W_T_G if start == "grasp" else W_T_C_guess.compose(detection.C_T_O)}
        if t == 0:
            factors += [gtsam.PriorFactorPose3(C(0), W_T_C_guess, gtsam.noiseModel.Diagonal.Sigmas(EXTRINSIC_SIGMAS)),
                        mg.factors.grasp_prior(G(0), X(0), gtsam.Pose3(), sigmas=[0.05] * 3 + [0.005] * 3)]
            values[C(0)] = W_T_C_guess
        else:
            factors.append(mg.factors.grasp_slip(X(t - 1), X(t), G(t - 1), G(t), sigmas=[1e-3] * 3 + [1e-4] * 3))
        step = mg.Step(factors, values)
        online.append(_judged(tracker.update(step), G_T_O, t))
        graph.add_step(step)
    return online, _judged(mg.estimators.BatchSmoother().solve(graph), G_T_O, steps - 1)


def _judged(est, G_T_O, t):
    H, cov = est.in_hand(G(t), X(t))
    e = mg.se3.local(G_T_O, H)
    return float(e @ np.linalg.solve(cov, e)), bool(est.report().warnings)


def _check(rig, seeds, configurations):
    inconsistent = {}
    for start, normals in configurations:
        bad = 0
        for seed in seeds:
            online, batch = sequence(rig, seed, start, normals)
            for where, (nees, warned) in zip([*(f"online step {t}" for t in range(len(online))), "batch"],
                                             [*online, batch]):
                assert warned or nees < BOUND, (f"seed {seed}, {start} start, normals {normals}, {where}: NEES "
                                                f"{nees:.1f} beyond χ²₆'s 99.9 % point without a warning")
            bad += batch[0] > BOUND
        inconsistent[start, normals] = bad
    return inconsistent


def test_no_inconsistent_estimate_goes_unreported(rig):
    seeds = range(3)
    inconsistent = _check(rig, seeds, [("camera", False), ("grasp", False)])
    assert inconsistent["camera", False] == len(seeds)  # the failure the warnings must catch does occur


@pytest.mark.slow
def test_no_inconsistent_estimate_goes_unreported_over_the_study(rig):
    _check(rig, range(20), [(start, normals) for start in ("grasp", "camera") for normals in (False, True)])
