"""A seeded rubiks-like tracking workload with ground truth, for estimator tests, benchmarks and Monte Carlo studies.

It reproduces the factor structure of the pre-touch Rubik's cube thesis'
tracking problem (the full experiment is the ``rubiks`` scenario): a 57 mm
cube held by a parallel gripper moves between steps only by regrasp
disturbances; at every step

* ``regrasp`` — X(t-1) → X(t), the regrasp disturbance (library factor),
* ``kinematic`` — a prior-like gripper pose G(t) from forward kinematics,
* ``vision_pose`` — a camera detection between the extrinsic C(0) and X(t),
* ``tactile_contact`` — contact points of the two finger pads (library factor),
* ``proximity_range`` — a few ToF beams hitting the top and a side face (library factor),

plus a tight calibration prior on C(0).  Every measurement is drawn from the
factor's own noise model around the truth (so Monte Carlo statistics are
exact), and initial values are what an online system has: G(t) from kinematics and
X(t) from G(t) and the nominal grasp (the dead-reckoning baseline of the
pre-touch Rubik's cube thesis).  Gross outliers (1 rad, 25 cm)
replace a given fraction of the vision detections.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X

from manipgraph import objects, se3
from manipgraph.factors.base import Factor, RobustKind, noise_model
from manipgraph.factors.motion import regrasp
from manipgraph.factors.proximity import proximity_range
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.factors.vision import vision_pose
from manipgraph.graph import Graph, Step
from manipgraph.records import ContactPoints, PoseDetection, ProximityBeams

SIGMA_REGRASP = np.array([0.02, 0.02, 0.02, 0.003, 0.003, 0.003])  # rad, m
SIGMA_KINEMATIC = np.array([0.005, 0.005, 0.005, 0.002, 0.002, 0.002])
SIGMA_VISION = np.array([0.03, 0.03, 0.03, 0.008, 0.008, 0.008])
SIGMA_CAMERA = np.array([0.001, 0.001, 0.001, 0.001, 0.001, 0.001])
SIGMA_CONTACT = 0.0005
# Contacts land within ±10 mm of the pad's face centre, 18.5 mm from the face's edges.  The pads do not observe
# the object's in-face translation (x, z), which only vision and the regrasp chain do (σ 3.6 mm at the
# Cramér–Rao bound, up to 15 mm off at the dead-reckoning start): contacts closer to an edge get carried
# over it by the estimate, where the box SDF creases, and the problem stops being near-Gaussian (at ±15 mm
# LM finds a second basin and the ANEES leaves its 95 % band).
CONTACT_SPREAD = 0.010
SIGMA_TOF = 0.001
OUTLIER_ROT, OUTLIER_T = 1.0, 0.25  # gross vision errors: rad, m

W_T_C_TRUE = gtsam.Pose3(gtsam.Rot3.RzRyRx(-2.2, 0.0, -1.57), np.array([0.9, 0.0, 1.2]))
W_T_O_START = gtsam.Pose3(gtsam.Rot3.RzRyRx(0.1, -0.05, 0.3), np.array([0.6, 0.1, 0.9]))
# The gripper grasps the cube across its ±y faces; fingers (sensor frames) face the cube along ±y_G.
O_T_G = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, 0.05]))
G_T_S = (gtsam.Pose3(gtsam.Rot3.Rx(np.pi / 2), np.array([0.0, -0.0285, -0.05])),
         gtsam.Pose3(gtsam.Rot3.Rx(-np.pi / 2), np.array([0.0, 0.0285, -0.05])))
G_T_TOF = gtsam.Pose3()  # ToF sensors on the palm (2 cm above the top face)


@dataclass
class TrackingProblem:
    """Ground truth and the measurement stream, one :class:`Step` per manipulation step."""

    truth: gtsam.Values
    steps: list[Step]
    model: object  # manipgraph.objects model of the cube
    n_steps: int

    def graph(self) -> Graph:
        """All steps in one graph (for batch smoothing)."""
        g = Graph(self.model)
        for s in self.steps:
            g.add_step(s)
        return g

    @property
    def object_keys(self) -> list[int]:
        return [X(t) for t in range(self.n_steps)]


def tracking_problem(n_steps: int, seed: int, *, noise_seed: int | None = None, contacts_per_finger: int = 4,
                     tof_beams: int = 3, vision_every: int | None = 1, outlier_fraction: float = 0.0,
                     robust: RobustKind | None = None) -> TrackingProblem:
    """A seeded rubiks-like sequence of ``n_steps`` steps (see module docstring).

    ``seed`` draws the design (grasps, where contacts and beams land);
    ``noise_seed`` (default ``seed``) draws every random quantity a factor
    models — measurement noise, outliers and the regrasp disturbances (which
    the regrasp factor treats as zero-mean noise) — so Monte Carlo trials share
    a design and sample exactly the factors' noise models.

    ``vision_every=None`` keeps only the first detection (it anchors the
    chain): the calibration C(0) then stays out of every later step, which is
    the pure chain workload whose per-step cost iSAM2 keeps flat — a variable
    shared by every step (a calibration seen at every frame) forces iSAM2 to
    re-eliminate the whole Bayes tree each step.
    """
    rng = np.random.default_rng(seed)
    noise = np.random.default_rng([seed, seed if noise_seed is None else noise_seed, 1])
    gross = np.random.default_rng([seed, seed if noise_seed is None else noise_seed, 2])  # outliers: own stream
    cube = objects.get("rubiks_cube")
    half = float(cube.extent[1]) / 2.0
    truth = gtsam.Values()
    truth.insert(C(0), W_T_C_TRUE)
    W_T_C0 = se3.perturb(W_T_C_TRUE, np.diag(SIGMA_CAMERA ** 2), noise)
    outlier = np.zeros(n_steps, dtype=bool)
    outlier[gross.choice(n_steps, int(round(outlier_fraction * n_steps)), replace=False)] = True
    steps: list[Step] = []
    W_T_O = W_T_O_START
    for t in range(n_steps):
        if t:
            W_T_O = se3.retract(W_T_O, noise.normal(0.0, SIGMA_REGRASP))  # the disturbance is the regrasp noise
        O_T_Gt = se3.retract(O_T_G, np.r_[rng.normal(0, 0.02, 3), 0.0, 0.0, rng.normal(0, 0.005)])
        W_T_G = W_T_O.compose(O_T_Gt)
        truth.insert(X(t), W_T_O)
        truth.insert(G(t), W_T_G)
        factors: list = []
        values = {}
        if t == 0:
            camera_prior = gtsam.PriorFactorPose3(C(0), W_T_C0, noise_model(sigmas=SIGMA_CAMERA))
            factors.append(Factor("calibration", camera_prior))
            values[C(0)] = W_T_C0
        else:
            factors.append(regrasp(X(t - 1), X(t), sigmas=SIGMA_REGRASP))
        G_meas = se3.perturb(W_T_G, np.diag(SIGMA_KINEMATIC ** 2), noise)
        factors.append(Factor("kinematic", gtsam.PriorFactorPose3(G(t), G_meas, noise_model(sigmas=SIGMA_KINEMATIC))))
        C_T_O = W_T_C_TRUE.between(W_T_O)
        C_T_O_meas = se3.perturb(C_T_O, np.diag(SIGMA_VISION ** 2), noise)
        if outlier[t]:
            C_T_O_meas = se3.retract(C_T_O, np.r_[_unit(gross) * OUTLIER_ROT, _unit(gross) * OUTLIER_T])
        if t == 0 or (vision_every is not None and t % vision_every == 0):
            detection = PoseDetection(C_T_O_meas, np.diag(SIGMA_VISION ** 2), stamp=float(t))
            factors.append(vision_pose(C(0), X(t), detection, robust=robust))
        for side, S_mount in zip((-1.0, 1.0), G_T_S):
            if contacts_per_finger == 0:
                break
            p_O = np.column_stack([rng.uniform(-CONTACT_SPREAD, CONTACT_SPREAD, contacts_per_finger),
                                   np.full(contacts_per_finger, side * half),
                                   rng.uniform(-CONTACT_SPREAD, CONTACT_SPREAD, contacts_per_finger)])
            p_O[:, 1] += noise.normal(0.0, SIGMA_CONTACT, contacts_per_finger)  # noise along the face normal
            p_S = se3.relative_points(W_T_O, W_T_G.compose(S_mount), p_O)
            contacts = ContactPoints(p_S, SIGMA_CONTACT, stamp=float(t))
            factors.append(tactile_contact(G(t), X(t), contacts, cube, mount=S_mount))
        if tof_beams:
            factors.append(_tof(rng, noise, cube, t, W_T_O, W_T_G, tof_beams, half))
        values[X(t)] = G_meas.compose(O_T_G.inverse())  # dead reckoning: held at the nominal grasp
        values[G(t)] = G_meas
        steps.append(Step(factors, values, stamp=float(t)))
    return TrackingProblem(truth, steps, cube, n_steps)


def _tof(rng, noise, cube, t: int, W_T_O, W_T_G, n: int, half: float) -> Factor:
    """ToF beams from the palm: the last one (of two or more) looks along −x_G at the +x face, the others
    along −z_G at the top face, so that with the finger pads every direction of the grasp is observed.

    Every hit lies ≥ 13 mm from the edges of its face: the box SDF has a crease along every edge,
    and a hit near one would switch the factor's Jacobian between faces within the estimation
    error (the problem would stop being the smooth, near-Gaussian one the tests and the
    Cramér–Rao bound assume)."""
    side = n >= 2
    n_top = n - 1 if side else n
    origin_S = np.column_stack([np.linspace(-0.012, 0.012, n_top) + rng.uniform(-0.002, 0.002, n_top),
                                rng.uniform(-0.012, 0.012, n_top), np.zeros(n_top)])
    direction_S = np.tile([0.0, 0.0, -1.0], (n_top, 1))
    normal_O = np.tile([0.0, 0.0, 1.0], (n_top, 1))
    if side:  # aimed at a point within 8 mm of the +x face's centre, whatever the grasp offset
        aim_O = np.array([[half, *rng.uniform(-0.008, 0.008, 2)]])
        aim_S = se3.relative_points(W_T_O, W_T_G.compose(G_T_TOF), aim_O)[0]
        origin_S = np.vstack([origin_S, [0.05, aim_S[1], aim_S[2]]])
        direction_S = np.vstack([direction_S, [-1.0, 0.0, 0.0]])
        normal_O = np.vstack([normal_O, [1.0, 0.0, 0.0]])
    W_T_S = W_T_G.compose(G_T_TOF)
    # Intersect each beam with the plane n_O · p_O = half of the face it looks at.
    o_O = se3.relative_points(W_T_S, W_T_O, origin_S)
    d_O = se3.rotate_vectors(W_T_O.inverse().compose(W_T_S), direction_S)
    cos = np.sum(normal_O * d_O, axis=1)
    r_true = (half - np.sum(normal_O * o_O, axis=1)) / cos
    r = r_true + noise.normal(0.0, SIGMA_TOF, n) / np.abs(cos)  # hit-point distance to the face ~ N(0, σ²)
    beams = ProximityBeams(origin_S, direction_S, r, SIGMA_TOF, max_range=0.3, stamp=float(t))
    return proximity_range(G(t), X(t), beams, cube, mount=G_T_TOF, free_samples=0)


def _unit(rng: np.random.Generator) -> np.ndarray:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)
