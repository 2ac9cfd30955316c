"""Tracking a user's own object in the hand, Monte Carlo: random pybullet shapes held by a Robotiq 2F-85 on a
Panda, a Kinect-class camera through the ICP front-end and two GelSight pads, slips and a regrasp, every pose
started from the carried-forward in-hand pose (through the multi-hypothesis start of
:mod:`manipgraph.frontends.hypotheses`), the library's default estimators (``IncrementalTracker()``, which converges each step, and
``BatchSmoother()``).

The small sequence runs in the default suite; ``-m slow`` runs the study (20 sequences × 25 steps), whose
numbers are in ``docs/inhand-monte-carlo.md``.
"""

from __future__ import annotations

import time
from pathlib import Path

import gtsam
import numpy as np
import pybullet_data
import pytest
from gtsam.symbol_shorthand import C, G, X
from scipy.stats import chi2

from manipgraph import objects, se3
from manipgraph.errors import MeasurementError, ModelError
from manipgraph.estimators import BatchSmoother, IncrementalTracker
from manipgraph.estimators.consistency import family_chi2, nees, pose_error
from manipgraph.factors import grasp_prior, grasp_slip, kinematic_pose_factor, noise_model, tactile_patch, vision_pose
from manipgraph.frontends.camera import depth_to_points
from manipgraph.frontends.hypotheses import candidates, choose
from manipgraph.frontends.icp import IcpRegistration
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.graph import Graph, Step
from manipgraph.objects import axis_angle
from manipgraph.robots import panda, robotiq_2f_85
from manipgraph.sim.scene import GraspScene

KINECT_SIGMA = 1.5e-3  # m along the ray at ~0.6 m
HOLD = [np.radians(0.05)] * 3 + [5e-5] * 3  # in-hand creep between steps while held (simulated and modelled)
SLIP = [np.radians(4.0)] * 3 + [4e-3] * 3  # a detected slip: up to 4° and 4 mm
REGRASP = [np.radians(5.0)] * 3 + [5e-3] * 3  # the new grasp about its nominal in-hand pose
CAMERA = [1e-3] * 3 + [1e-3] * 3  # extrinsic prior (calibrated camera)
# Nominal in-hand poses G_T_O (the object centred between the pads, 14 cm out of the gripper base): the grasp
# takes the one that puts the shape's thinnest side between the pads (x, the closing axis), so that slips never
# push it into the open fingers; a regrasp turns it about the closing axis.
GRASPS = tuple(se3.pose(axis_angle(a, np.pi / 2), [0.0, 0.0, 0.14]) for a in ([0, 0, 1], [1, 0, 0], [0, 1, 0]))
GRASPS = (se3.pose(t=[0.0, 0.0, 0.14]), *GRASPS)
TURNS = (np.pi / 2, np.pi, -np.pi / 2)


def _shape(index: int):
    path = Path(pybullet_data.getDataPath()) / "random_urdfs" / f"{index:03d}" / f"{index:03d}.urdf"
    return objects.from_urdf(path)


def _first_fit(act, poses: list[gtsam.Pose3], name: str) -> gtsam.Pose3:
    """Grasp (``act``: scene.grasp or scene.regrasp) at the first of ``poses`` that fits the gripper."""
    for G_T_O in poses:
        try:
            act(G_T_O)
            return G_T_O
        except ModelError:  # this pose does not fit the open gripper or its pads miss the shape
            continue
    raise ModelError(f"no grasp of {name} fits the gripper")


def _grasps(model) -> list[gtsam.Pose3]:
    """The nominal grasps, thinnest side between the pads first."""
    vertices = np.asarray(model.mesh.vertices)
    return sorted(GRASPS, key=lambda G_T_O: float(np.ptp(se3.transform_points(G_T_O, vertices)[:, 0])))


def _turned(G_T_O: gtsam.Pose3) -> list[gtsam.Pose3]:
    """Regrasps of ``G_T_O``: turned about the closing axis through the grasp centre."""
    c = se3.translation(G_T_O)
    return [se3.pose(axis_angle([1, 0, 0], a) @ se3.rotation(G_T_O), c) for a in TURNS]


def run_sequence(index: int, steps: int, seed: int, slips: tuple[int, ...], regrasp_at: int,
                 trackers: dict | None = None, robust_start: bool = True) -> dict:
    """One sequence: each online tracker's (default: ``"online"``, the default IncrementalTracker,
    updated once a step; a tracker may be a callable ``step -> Estimate``) and the default
    BatchSmoother's errors (mm, deg),
    NEES and the online per-step cost.  With ``robust_start`` every X(t) starts where
    :func:`manipgraph.frontends.hypotheses.choose` puts it (carried-forward prediction or ICP, each refined on the
    step's factors with the neighbours held); without, at the carried-forward pose itself."""
    trackers = {"online": IncrementalTracker().update} if trackers is None \
        else trackers
    model = _shape(index)
    arm = panda()
    scene = GraspScene(model, robotiq_2f_85(), arm, seed=seed, creep=HOLD)
    rng = np.random.default_rng([seed, 1])
    q0 = scene.q_arm.copy()
    nominal = _first_fit(scene.grasp, _grasps(model), model.name)
    scene.W_T_C = scene.camera()
    # the calibrated extrinsic: the true camera pose off by a draw of the calibration's own σ
    W_T_C_cal = scene.W_T_C.compose(se3.expmap(rng.normal(0.0, CAMERA)))
    icp = IcpRegistration(model)
    graph = Graph(model)
    truth = []
    truth_values = gtsam.Values()
    online = {name: ([], [], []) for name in trackers}  # poses, covariances, seconds
    H = nominal  # the carried-forward in-hand pose G⁻¹X
    latest = None  # the first tracker's estimate after the previous step
    for t in range(steps):
        if t in slips:
            scene.slip(rng.uniform(2e-3, 4e-3), np.radians(rng.uniform(1.0, 4.0)))
        elif t == regrasp_at:
            nominal = _first_fit(scene.regrasp, _turned(nominal), model.name)
        scene.move(q0 + rng.uniform(-0.05, 0.05, arm.n_joints) * (np.arange(arm.n_joints) < 7))
        frame = scene.observe()
        kin = kinematic_pose_factor(G(t), arm, frame.joints.q, frame.joints.sigma, link="panda_link8")
        W_T_G0 = arm.fk(frame.joints.q, "panda_link8")
        if frame.event == "regrasp":
            H = nominal
        W_T_O0 = W_T_G0.compose(H)  # the natural start: the previous in-hand pose carried forward
        factors = [kin]
        values = {G(t): W_T_G0, X(t): W_T_O0}
        if t == 0:
            factors.append(gtsam.PriorFactorPose3(C(0), W_T_C_cal, noise_model(sigmas=CAMERA)))
            values[C(0)] = W_T_C_cal
        p_C = depth_to_points(frame.depth, scene.K)
        W_T_C = W_T_C_cal if latest is None else latest.pose(C(0))
        detection = icp.register(p_C, W_T_C.between(W_T_O0), KINECT_SIGMA, noise="ray").as_detection()
        factors.append(vision_pose(C(0), X(t), detection))
        for pad, image in zip(scene.pads, frame.gelsight):
            try:
                patch = depth_image_to_patch(image, scene.gelsight_sigma) if image is not None else None
            except MeasurementError:  # the pad only grazes the object: no pixel clear of the contact's rim
                patch = None
            if patch is not None:
                factors.append(tactile_patch(G(t), X(t), patch, model, mount=pad.B_T_S(frame.q_gripper)))
        if t > 0:
            if frame.event == "regrasp":
                factors.append(grasp_prior(G(t), X(t), nominal, sigmas=REGRASP))
            else:
                factors.append(grasp_slip(X(t - 1), X(t), G(t - 1), G(t), sigmas=SLIP if frame.event == "slip"
                                          else HOLD))
        if robust_start:
            context = gtsam.Values()
            context.insert(G(t), W_T_G0)
            context.insert(C(0), W_T_C)
            if latest is not None:
                context.insert(X(t - 1), latest.pose(X(t - 1)))
                context.insert(G(t - 1), latest.pose(G(t - 1)))
            starts = candidates(W_T_O0, [detection.C_T_O], W_T_M=W_T_C, flips=False)
            values[X(t)] = choose(factors, X(t), starts, context).W_T_O
        step = Step(factors, values)
        graph.add_step(step)
        for name, update in trackers.items():
            start = time.perf_counter()
            est = update(step)
            online[name][2].append(time.perf_counter() - start)
            online[name][0].append(est.pose(X(t)))
            online[name][1].append(est.covariance(X(t)))
            if name == next(iter(trackers)):  # the first tracker carries the in-hand pose forward
                latest = est
                H = est.pose(G(t)).between(est.pose(X(t)))
        truth.append(frame.W_T_O)
        truth_values.insert(X(t), frame.W_T_O)
        truth_values.insert(G(t), frame.W_T_G)
    truth_values.insert(C(0), scene.W_T_C)
    batch = BatchSmoother().solve(graph)
    out = {"cost_s": {name: np.array(v[2]) for name, v in online.items()}, "graph": graph, "truth": truth_values}
    runs = [(name, v[0], v[1]) for name, v in online.items()]
    runs.append(("batch", [batch.pose(X(t)) for t in range(steps)], [batch.covariance(X(t)) for t in range(steps)]))
    for name, poses, covs in runs:
        err = np.array([pose_error(T, P) for P, T in zip(poses, truth)])
        out[name] = {"mm": 1e3 * np.linalg.norm(err[:, 3:], axis=1), "deg": np.degrees(np.linalg.norm(err[:, :3], axis=1)),
                     "nees": np.array([nees(e, S) for e, S in zip(err, covs)])}
    return out


def summary(runs: list[dict]) -> dict:
    """Pooled errors, worst sequence mean, ANEES per estimator; per-step cost (median, p95) per tracker."""
    s = {}
    for name in [k for k in runs[0] if k not in ("cost_s", "graph", "truth")]:
        mm = np.concatenate([r[name]["mm"] for r in runs])
        s[name] = {"mean_mm": float(mm.mean()), "max_mm": float(mm.max()),
                   "mean_deg": float(np.concatenate([r[name]["deg"] for r in runs]).mean()),
                   "worst_sequence_mm": float(max(r[name]["mm"].mean() for r in runs)),
                   "anees": float(np.concatenate([r[name]["nees"] for r in runs]).mean()),
                   "n": int(mm.size)}
    for name in runs[0]["cost_s"]:
        cost = np.concatenate([r["cost_s"][name] for r in runs])
        s[name]["cost_ms"] = {"median": float(1e3 * np.median(cost)), "p95": float(1e3 * np.percentile(cost, 95))}
    return s


def band(n: int, dof: int = 6) -> tuple[float, float]:
    """The 95 % χ² band of the ANEES of ``n`` NEES values of ``dof`` each."""
    return chi2.ppf(0.025, dof * n) / n, chi2.ppf(0.975, dof * n) / n


def assert_meets_the_targets(s: dict, name: str, two_sided: bool = True) -> None:
    lo, hi = band(s[name]["n"])
    assert s[name]["mean_mm"] <= 0.15 and s[name]["mean_deg"] <= 0.15, s[name]
    assert s[name]["worst_sequence_mm"] <= 0.5, s[name]
    assert (lo if two_sided else 0.0) <= s[name]["anees"] <= hi, (s[name], lo, hi)


@pytest.fixture(scope="module")
def small_run():
    return run_sequence(0, 6, seed=0, slips=(2,), regrasp_at=4)


@pytest.fixture(scope="module")
def small(small_run):
    return summary([small_run])


@pytest.mark.parametrize("name", ["online", "batch"])
def test_small_sequence_meets_the_targets(small, name):
    """Six steps of one shape, with a slip and a regrasp: the accuracy targets, and no overconfidence (six NEES
    values of one sequence are too few and too correlated for the band's lower side)."""
    assert_meets_the_targets(small, name, two_sided=False)


def test_each_sensor_model_is_the_simulators_at_the_truth(small_run):
    """The six steps' factors at the true state, per family: the whitened residual projected on what each factor
    observes is χ² with the Jacobian's rank (``family_chi2``).  Kinematics, the camera's ICP pose (range
    residual) and the camera's calibration prior must lie in the two-sided 99.9 % band; the tactile patches
    below its upper end and above half of it (the per-point Huber weights and oblique contacts make them claim
    somewhat less than their data hold, ≈ 0.75 at the study's scale); grasp / slip and the new grasp are upper
    bounds by design (the slip and grasp disturbances are drawn inside their σ).  Each wrong model the
    Monte Carlo study found lands far outside: the point-to-surface ICP pose at 4–6 per rank, the regrasp
    factor that keeps the object still in the world at ~300."""
    stats = family_chi2(small_run["graph"], small_run["truth"])
    assert set(stats) == {"kinematic", "gtsam", "vision_pose", "tactile_patch", "grasp_slip", "grasp_prior"}
    for family, (c, rank) in stats.items():
        lo, hi = chi2.ppf([0.0005, 0.9995], rank)
        if family in ("kinematic", "gtsam", "vision_pose"):
            assert lo < c < hi, (family, c / rank, rank)
        elif family == "tactile_patch":
            assert 0.5 * rank < c < hi, (family, c / rank, rank)
        else:
            assert c < hi, (family, c / rank, rank)


@pytest.mark.slow
def test_monte_carlo_twenty_sequences_of_twenty_five_steps():
    """The first 20 of pybullet's random shapes the Robotiq can hold through its slips and regrasp (a quarter
    of them are too wide for the open gripper at every nominal grasp, or slip into the open fingers)."""
    runs = []
    for k in range(40):
        try:
            runs.append(run_sequence(k, 25, seed=k, slips=(6, 15), regrasp_at=11))
        except ModelError:
            continue
        if len(runs) == 20:
            break
    s = summary(runs)
    print(s)
    for name in ("online", "batch"):
        assert_meets_the_targets(s, name)
