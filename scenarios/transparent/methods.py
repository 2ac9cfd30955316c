"""The pose refiners compared on the same scenes and the same nine starts (SilRef, §IV).

* :func:`icp` — the paper's depth baseline: open3d point-to-point ICP of the model's visible surface at
  the start against the depth points inside the detection mask, on the *transparent* depth image.
* :func:`silref` — SilRef as published (§III, §IV-A1), in torch on CPU: pose as a unit quaternion and a
  translation (camera frame), the symmetric ray–point loss of eq. 1 over the visible model points
  (visibility recomputed every iteration), plus the tactile loss of eq. 2 — eq. 3 when the contacts are
  coplanar — or the supporting-surface loss of eq. 4 (in centimetres, Huber, 1/β above the plane), all
  weighted equally, Adam (lr 0.005) for 100 iterations.
* :func:`graph` — the library: :func:`~manipgraph.factors.silhouette.silhouette` ray–point factors,
  :func:`~manipgraph.factors.tactile_contact.tactile_contact` factors on the hand's pose ``G`` with the
  kinematics' prior (the per-scene bias is estimated, not suffered) or
  :func:`~manipgraph.factors.support.supporting_surface`, the start as a loose prior, solved by
  the configured estimator (``estimator``, LM by default).  Coplanar contacts need no special case: the
  contact rows observe what they observe.  :func:`graph_multistart` solves from the start and its
  flipped alternatives and keeps the lowest whitened error.

``silhouette`` / ``cue`` switch the two kinds of supervision (Table II's ablation rows).
"""

from __future__ import annotations

from contextlib import contextmanager
from dataclasses import dataclass

import gtsam
import numpy as np
import open3d as o3d
import torch
from gtsam.symbol_shorthand import C, G, X

from manipgraph import se3
from manipgraph.errors import EstimationError
from manipgraph.estimators.config import solve
from manipgraph.estimators.estimate import Report
from manipgraph.factors.base import noise_model
from manipgraph.factors.silhouette import silhouette as silhouette_factor
from manipgraph.factors.support import supporting_surface
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.frontends.camera import depth_to_points
from manipgraph.graph import Graph
from manipgraph.scenarios.transparent.config import TransparentConfig
from manipgraph.scenarios.transparent.world import Scene

CAMERA_SIGMA = 1e-5  # the camera extrinsic is known (calibrated); a stiff prior holds it
SURFACE_CM = 100.0  # eq. 4 is computed in centimetres (§IV-A1)


@dataclass(frozen=True)
class Outcome:
    """One refined pose and whether the method ran (False: it kept the start — no detection or no depth)."""

    W_T_O: gtsam.Pose3
    ran: bool = True
    error: float = float("nan")  # the graph's whitened error at the solution (multistart picks by it)
    covariance: np.ndarray | None = None  # the graph's 6×6 marginal of X (body frame, [ω; v])
    report: Report | None = None  # the graph's report (χ² per factor family) at the solution


# ----------------------------------------------------------------------------------------- ICP baseline
def icp(config: TransparentConfig, scene: Scene, start: gtsam.Pose3) -> Outcome:
    """Point-to-point ICP from ``start`` on the transparent depth inside the detection mask."""
    if scene.detection is None:
        return Outcome(start, ran=False)
    depth = np.where(scene.detection.mask, scene.view.depth, 0.0)
    if not np.any(depth > 0):
        return Outcome(start, ran=False)
    target = depth_to_points(depth, scene.detection.K)
    C_T_start = scene.W_T_C.between(start)
    points, normals = scene.model.surface_samples(config.silref.points, seed=1)
    camera_O = se3.inverse_transform_points(C_T_start, np.zeros((1, 3)))[0]
    seen = scene.model.visible(camera_O, points, normals)
    source = se3.transform_points(C_T_start, points[seen] if seen.any() else points)
    result = o3d.pipelines.registration.registration_icp(
        _cloud(source), _cloud(target), config.depth.icp_max_distance, np.eye(4),
        o3d.pipelines.registration.TransformationEstimationPointToPoint(),
        o3d.pipelines.registration.ICPConvergenceCriteria(max_iteration=config.depth.icp_iterations))
    return Outcome(scene.W_T_C.compose(se3.from_matrix(result.transformation)).compose(C_T_start))


def _cloud(p: np.ndarray) -> o3d.geometry.PointCloud:
    return o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(p, dtype=float)))


# ----------------------------------------------------------------------------------------- SilRef
def silref(config: TransparentConfig, scene: Scene, start: gtsam.Pose3, *, silhouette: bool = True,
           cue: bool = True) -> Outcome:
    """SilRef (eqs. 1–4) by Adam from ``start``; returns the final iterate."""
    if silhouette and scene.detection is None:
        return Outcome(start, ran=False)
    with _torch_threads(1):
        return _silref(config, scene, start, silhouette, cue)


@contextmanager
def _torch_threads(n: int):
    """Torch's intra-op threads set to ``n`` for the block: SilRef's tensors are a few hundred rows, and on a
    small shared machine torch's default thread pool makes every iteration many times slower
    (``docs/scenarios/transparent.md``)."""
    saved = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(saved)


def _silref(config: TransparentConfig, scene: Scene, start: gtsam.Pose3, silhouette: bool, cue: bool) -> Outcome:
    cfg = config.silref
    model = scene.model
    points_O, normals_O = model.surface_samples(cfg.points, seed=1)
    P = torch.as_tensor(points_O)
    C_T_start = scene.W_T_C.between(start)
    q = torch.tensor(C_T_start.rotation().toQuaternion().coeffs()[[3, 0, 1, 2]], requires_grad=True)  # w x y z
    t = torch.tensor(se3.translation(C_T_start), requires_grad=True)
    rays = torch.tensor(scene.rays.d_C) if silhouette else None
    cue_loss = _cue(config, scene) if cue else None
    opt = torch.optim.Adam([q, t], lr=cfg.lr)
    for _ in range(cfg.iterations):
        opt.zero_grad()
        R = _quaternion_matrix(q)
        P_C = P @ R.T + t
        loss = torch.zeros((), dtype=torch.float64)
        if silhouette:
            with torch.no_grad():
                camera_O = (-(R.T @ t)).numpy()
            seen = torch.as_tensor(model.visible(camera_O, points_O, normals_O))
            if bool(seen.any()):
                loss = loss + ray_point_loss(rays, P_C[seen])
        if cue_loss is not None:
            loss = loss + cue_loss(P_C)
        loss.backward()
        opt.step()
    with torch.no_grad():
        R = _quaternion_matrix(q).numpy()
        C_T_O = se3.pose(R, t.numpy())
    return Outcome(scene.W_T_C.compose(C_T_O))


def ray_point_loss(rays: torch.Tensor, P_C: torch.Tensor) -> torch.Tensor:
    """SilRef eq. 1: ½ mean over points of the nearest ray's distance + ½ mean over rays of the nearest point's."""
    along = P_C @ rays.T  # (n_p, n_r)
    d2 = (P_C * P_C).sum(dim=1, keepdim=True) - along * along
    d = torch.sqrt(torch.clamp(d2, min=1e-14))
    return 0.5 * d.min(dim=1).values.mean() + 0.5 * d.min(dim=0).values.mean()


def _cue(config: TransparentConfig, scene: Scene):
    """The geometric loss of the scene, as a function of the model points in the camera frame."""
    C_T_W = scene.W_T_C.inverse()
    if scene.plane_W is not None:
        n_C = torch.as_tensor(se3.rotation(C_T_W) @ scene.plane_W.n_W)
        p_surf = torch.as_tensor(se3.transform_points(C_T_W, (scene.plane_W.offset * scene.plane_W.n_W)[None])[0])
        beta = config.silref.beta

        def surface(P_C):  # eq. 4, in centimetres
            crit = SURFACE_CM * ((P_C - p_surf) @ n_C).min()
            h = torch.nn.functional.huber_loss(crit, torch.zeros_like(crit), delta=1.0)
            return h if crit < 0 else h / beta

        return surface
    T_C = se3.transform_points(C_T_W.compose(scene.W_T_G_reported), scene.contacts.p_S)
    T = torch.as_tensor(T_C)
    centred = T_C - T_C.mean(axis=0)
    eigval, eigvec = np.linalg.eigh(centred.T @ centred / len(T_C))
    if len(T_C) <= 3 or eigval[1:].sum() >= config.silref.coplanar * eigval.sum():
        n = torch.as_tensor(eigvec[:, 0])
        origin = torch.as_tensor(T_C.mean(axis=0))

        def tactile_coplanar(P_C):  # eq. 3: nearest projected model point, plus a tenth of its plane distance
            d_plane = (P_C - origin) @ n
            proj = P_C - d_plane[:, None] * n
            dist = torch.cdist(T, proj)
            nearest = dist.argmin(dim=1)
            return (dist.gather(1, nearest[:, None]).squeeze(1) + d_plane[nearest].abs() / 10.0).sum()

        return tactile_coplanar

    def tactile(P_C):  # eq. 2
        return torch.cdist(T, P_C).min(dim=1).values.sum()

    return tactile


def _quaternion_matrix(q: torch.Tensor) -> torch.Tensor:
    w, x, y, z = q / q.norm()
    return torch.stack([
        torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)]),
        torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)]),
        torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]),
    ])


# ----------------------------------------------------------------------------------------- factor graph
def build_graph(config: TransparentConfig, scene: Scene, start: gtsam.Pose3, *, silhouette: bool = True,
                cue: bool = True, views: int | None = None) -> Graph:
    """Silhouettes of the first ``views`` views (all by default; a missed detection adds none) + (contacts on
    the hand's pose with its kinematic prior | the table) + the start as a prior."""
    g = config.graph
    graph = Graph(scene.model)
    graph.insert(X(0), start)
    graph.add(gtsam.PriorFactorPose3(X(0), start, noise_model(
        sigmas=[g.prior_rotation] * 3 + [g.prior_translation * scene.size] * 3, field="graph.prior_*")))
    for k, view in enumerate(scene.views[:views] if silhouette else ()):
        if view.rays is None:
            continue
        graph.insert(C(k), view.W_T_C)
        graph.add(gtsam.PriorFactorPose3(C(k), view.W_T_C, noise_model(sigmas=[CAMERA_SIGMA], dim=6)))
        C_T_G = None if scene.W_T_G_reported is None else view.W_T_C.between(scene.W_T_G_reported)
        occluders = [box.expressed_in(C_T_G) for box in scene.hand_boxes_G] if g.occluders and C_T_G is not None else []
        graph.add(silhouette_factor(C(k), X(0), view.rays, scene.model, n_samples=g.samples, seed=1,
                                    occluders=occluders))
    if cue and scene.plane_W is not None:
        graph.add(supporting_surface(X(0), scene.plane_W, scene.model, sigma=g.sigma_surface,
                                     beta=config.silref.beta))
    elif cue:
        t = config.tactile
        graph.insert(G(0), scene.W_T_G_reported)
        graph.add(gtsam.PriorFactorPose3(G(0), scene.W_T_G_reported, noise_model(
            sigmas=[t.bias_rotation] * 3 + [t.bias_translation] * 3, field="tactile.bias_*")))
        graph.add(tactile_contact(G(0), X(0), scene.contacts, scene.model,
                                  mount=gtsam.Pose3()))
    return graph


def graph(config: TransparentConfig, scene: Scene, start: gtsam.Pose3, *, silhouette: bool = True,
          cue: bool = True, views: int | None = None) -> Outcome:
    """One solve of :func:`build_graph` from ``start`` (the start kept when no view detected the object)."""
    if silhouette and all(v.detection is None for v in scene.views[:views]):
        return Outcome(start, ran=False)
    problem = build_graph(config, scene, start, silhouette=silhouette, cue=cue, views=views)
    try:
        est = solve(config.estimator, problem)
    except EstimationError:
        return Outcome(start, ran=False)
    return Outcome(est.pose(X(0)), error=problem.error(est.values()), covariance=est.covariance(X(0)),
                   report=est.report())


def alternatives(scene: Scene, start: gtsam.Pose3, n: int) -> list[gtsam.Pose3]:
    """The start, then its flips by π about the object's own x axis (upside down) and about the camera's
    viewing axis through the object (the silhouette's mirror image): the minima SilRef's gradient descent
    cannot leave."""
    view_axis = se3.rotation(scene.W_T_C)[:, 2]
    R_view = gtsam.Rot3.AxisAngle(gtsam.Point3(*view_axis), np.pi).matrix()
    flips = [start, start.compose(gtsam.Pose3(gtsam.Rot3.Rx(np.pi), np.zeros(3))),
             se3.pose(R_view @ se3.rotation(start), se3.translation(start))]
    return flips[:n]


def graph_multistart(config: TransparentConfig, scene: Scene, start: gtsam.Pose3) -> Outcome:
    """:func:`graph` from each of :func:`alternatives`, keeping the lowest final whitened error."""
    outcomes = [graph(config, scene, s) for s in alternatives(scene, start, config.graph.starts)]
    ran = [o for o in outcomes if o.ran]
    return min(ran, key=lambda o: o.error) if ran else outcomes[0]
