"""The in-hand pose estimators compared on the same handovers (the in-hand RGB+GelSight paper, §VI).

* :func:`template` — the thesis's method: the shipped autoencoders (or PCA),
  mean cosine similarity over the sensors of the chosen set, the best of the
  coarse bank (5 mm / 5°), then the fine search (1 mm / 1°) around it, rendered
  on demand (:class:`manipgraph.frontends.template.TemplateMatcher`).
* :func:`graph` — the matcher's fine-searched best and its coarse top-k
  (non-maximum suppressed) as starts (:func:`starts`); per start one factor graph over the in-hand pose ``X(0) = G_T_O``
  (frame G = the gripper): a silhouette factor per palm camera that sees the
  object (SilRef's ray–point loss on the full-resolution mask, with a
  Geman–McClure kernel on each ray–point pair, and per view the max-mixture
  of a right mask, a boundary grown or eroded as a whole and a lost disc —
  ``graph.boundary_px``, ``graph.mask_faults`` — so that a mask that lost
  most of the object stops pulling; with ``camera.occlude`` and
  ``graph.occluders`` the fingers' boxes at the measured opening hide the
  model samples behind them, as they hide the object from the mask), a
  tactile-patch factor per GelSight pad in contact, each at its pad pose from
  the gripper's kinematics at the measured opening (the grasp geometry: both
  pads' surfaces bound the object from either side), cameras and gripper held
  by tight priors (known mounts), and the start itself as a front-end pose
  prior with the covariance of its suppression neighbourhood (``graph.start_prior``,
  :func:`start_covariance`); each pad's contact region is eroded by
  ``graph.patch_erode_px`` first (the gel reports a larger contact than the
  rigid one: its boundary pixels are not on the object).
  Solved by the configured ``estimator`` (Levenberg–Marquardt by default); the solution with the smallest negative
  log-posterior wins (:func:`best_start`: its sensor factors' whitened error
  less the log prior of its start, :func:`start_log_prior`); its marginal
  covariance is reported.
"""

from __future__ import annotations

import dataclasses
import time
from functools import lru_cache
from typing import NamedTuple

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X
from scipy import ndimage

from manipgraph import objects, se3
from manipgraph.errors import EstimationError, FactorError, MeasurementError
from manipgraph.estimators.config import solve
from manipgraph.estimators.estimate import Report
from manipgraph.factors import silhouette, tactile_patch
from manipgraph.frontends.silhouette import mask_to_rays
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.frontends.template import TemplateMatcher, downsample, load_encoders, pca_encoders
from manipgraph.graph import Graph
from manipgraph.records import TactileDepthImage, TactilePatch
from manipgraph.scenarios.inhand import world
from manipgraph.scenarios.inhand.config import SENSOR_SETS, InHandConfig
from manipgraph.sim import templates

FIXED_SIGMA = 1e-6  # m / rad: camera mounts and the gripper frame are known


@lru_cache(maxsize=8)
def _bank(config_json: str, name: str):
    config, sub = InHandConfig.model_validate_json(config_json), world.SUBJECTS[name]
    t0 = time.perf_counter()
    bank = templates.build_bank(objects.get(name), world.config_rig(config), sub.family, world.grid(config, sub))
    return bank, time.perf_counter() - t0


def _bank_config(config: InHandConfig) -> str:
    """The parts of the config the bank depends on (so ablations and noise settings share one bank)."""
    keep = {"camera": config.camera.model_dump(), "gelsight": {"rows": config.gelsight.rows,
                                                               "cols": config.gelsight.cols},
            "handover": config.handover.model_dump(), "matcher": config.matcher.model_dump(exclude={"sensors"})}
    return InHandConfig.model_validate(keep).model_dump_json()


def bank_and_build_time(config: InHandConfig, sub: world.Subject):
    """The template bank of ``sub`` and the seconds its first request in this process took (0.2 s from disk)."""
    return _bank(_bank_config(config), sub.name)


@lru_cache(maxsize=8)
def _matcher(bank_json: str, name: str, encoder: str, sensors: str) -> TemplateMatcher:
    bank, _ = _bank(bank_json, name)
    enc = load_encoders() if encoder == "learned" else pca_encoders(bank)
    return TemplateMatcher(bank, enc, objects.get(name).symmetry, sensors=SENSOR_SETS[sensors])


def matcher(config: InHandConfig, sub: world.Subject) -> TemplateMatcher:
    return _matcher(_bank_config(config), sub.name, config.matcher.encoder, config.matcher.sensors)


@lru_cache(maxsize=8)
def _renderer(bank_json: str, name: str):
    config = InHandConfig.model_validate_json(bank_json)
    return templates.bank_renderer(objects.get(name), world.config_rig(config), world.SUBJECTS[name].family)


def observation(config: InHandConfig, ho: world.Handover) -> dict:
    """The handover's images at the template resolution (masks block-averaged)."""
    obs = {}
    for name, mask in ho.masks.items():
        obs[name] = None if mask is None else downsample(mask, config.camera.observed_factor)
    obs.update(ho.depth)
    return obs


def _fine(config: InHandConfig, ho: world.Handover, k: int = 1):
    """The matcher's top-``k`` after its fine search (the thesis's method for k = 1)."""
    m = config.matcher
    return matcher(config, ho.subject).match(
        observation(config, ho), k=k, refine=_renderer(_bank_config(config), ho.subject.name),
        fine_steps=(m.fine_angle, m.fine_length, m.fine_length, m.fine_penetration),
        fine_window=m.fine_window, passes=m.fine_passes)


def template(config: InHandConfig, ho: world.Handover) -> gtsam.Pose3:
    return _fine(config, ho)[0].M_T_O


class Solution(NamedTuple):
    """The graph method's answer: the in-hand pose, its 6×6 body-frame covariance, the index of the winning start
    (−1: every start failed) and the winning solve's report (None then)."""

    G_T_O: gtsam.Pose3
    covariance: np.ndarray
    start: int
    report: Report | None


def graph(config: InHandConfig, ho: world.Handover) -> Solution:
    """The best of the graph solves (:func:`best_start`) from :func:`starts`."""
    poses, covs = starts(config, ho)
    model = objects.get(ho.subject.name)
    return best_start(config, ho, model, world.config_rig(config), poses,
                      covs if config.graph.start_prior else None, fallback=covs[0])


def starts(config: InHandConfig, ho: world.Handover) -> tuple[list[gtsam.Pose3], list[np.ndarray]]:
    """The graph's starts and their front-end prior covariances: the matcher's fine-searched best (the
    ``template`` answer, so the graph never starts worse than it), then its coarse top-``graph.hypotheses``
    (non-maximum suppressed); with ``graph.flip_starts``, for an object whose ends differ (θ over a full turn:
    series B) each followed by its flip (:func:`flip`), which the matcher's features may rank anywhere when a
    lost part of a mask takes the feature that tells the ends apart.  Every prior is :func:`start_covariance`
    of the coarse cell: the fine best lies within ±``matcher.fine_window`` fine steps of the coarse best,
    inside the coarse neighbourhood that prior describes."""
    coarse = matcher(config, ho.subject).match(observation(config, ho), k=config.graph.hypotheses)
    poses = [_fine(config, ho)[0].M_T_O] + [h.M_T_O for h in coarse]
    if config.graph.flip_starts and ho.subject.family.theta_period > np.pi + 1e-9:
        poses = [q for p in poses for q in (p, flip(p, ho.subject))]
    cov = start_covariance(coarse[0].measurement.covariance)
    return poses, [cov] * len(poses)


def flip(G_T_O: gtsam.Pose3, sub: world.Subject) -> gtsam.Pose3:
    """The pose turned end for end about the object's centre between the pads: a half turn about the closing
    axis (the family's pad normal in O) through the object's bounding-box centre on its long axis — the
    silhouette and the pads' contact are nearly unchanged, only the ends swap (the paper's ×¹⁻³ failures)."""
    lo, hi = objects.get(sub.name).bounds
    axis = np.asarray(sub.family.axis_O, dtype=float)
    centre = 0.5 * float(axis @ (lo + hi)) * axis
    half_turn = se3.pose(R=gtsam.Rot3.Rodrigues(np.pi * np.asarray(sub.family.normal_O, dtype=float)).matrix())
    O_T_O = se3.pose(t=centre).compose(half_turn).compose(se3.pose(t=-centre))
    return G_T_O.compose(O_T_O)


def start_covariance(cell: np.ndarray) -> np.ndarray:
    """The front-end prior of a coarse hypothesis: uniform over ±1 grid step around it, ``(2·step)²/12 = 4 × cell``.

    The matcher's hypothesis covariance is its own grid cell's (``step²/12``),
    but its non-maximum suppression keeps one hypothesis per ±1-step
    neighbourhood, and the coarse best of a noisy observation is the cell next
    to the truth's as often as the truth's own: the truth of a correct
    hypothesis lies within that neighbourhood, not within its cell.
    """
    return 4.0 * np.asarray(cell, dtype=float)


def best_start(config: InHandConfig, ho: world.Handover, model, rig: templates.InHandRig,
               starts: list[gtsam.Pose3], covariances: list[np.ndarray] | None = None,
               fallback: np.ndarray | None = None) -> Solution:
    """One graph solved from each start; the solution with the smallest negative log-posterior: its sensor
    factors' whitened error (silhouettes and patches, the start prior left out: the negative log-likelihood of
    the images under the graph's own noise model) minus the log prior probability of its start
    (:func:`start_log_prior`); its covariance, index and report.

    Refinement and selection use one model: SilRef's silhouette loss with the
    Geman–McClure kernel on each ray–point pair (``graph.silhouette_scale``):
    a lost part of a mask, or a grown rim, costs each hypothesis about its area
    rather than the square of its size, so it neither drags the pose nor
    decides between starts, while a flipped test tube, whose flat top covers
    pixels its round bottom does not, still pays for its unexplained points.
    The start prior is left out of the comparison because each start's prior
    is centred on that start.

    With ``covariances``, each start is also a front-end pose prior on ``X(0)``
    with that covariance (:func:`start_covariance`): the silhouettes alone do
    not hold the slide along the bar when a camera sees the bar's end leave
    its image, and LM could otherwise wander 20 mm along it from a 2 mm start.

    A start from which the solve fails (e.g. an iterate at which a camera sees
    none of the object's samples) is dropped; when every start fails the
    first start is returned with the ``fallback`` covariance (index −1), or
    EstimationError is raised without one.
    """
    best = None
    log_prior = start_log_prior(config, len(starts))
    for i, start in enumerate(starts):
        prior = None if covariances is None else covariances[i]
        g = build_graph(config, ho, model, rig, start, prior)
        try:
            est = solve(config.estimator, g)
            err = sensor_error(config, ho, model, rig, est.pose(X(0))) - log_prior[i]
            if best is None or err < best[0]:
                best = (err, Solution(est.pose(X(0)), est.covariance(X(0)), i, est.report()))
        except (FactorError, EstimationError):
            continue
    if best is None:
        if fallback is None:
            raise EstimationError(f"inhand graph: the solve failed from all {len(starts)} starts")
        return Solution(starts[0], fallback, -1, None)
    return best[1]


def start_log_prior(config: InHandConfig, n: int) -> np.ndarray:
    """log P(start i is the right basin) for ``n`` starts, the first the matcher's fine-searched best.

    The matcher's best is right with the probability ``graph.matcher_prior``
    (its measured success on the calibration sweep, which the reported
    sweeps do not use); the rest of the mass is shared evenly by the other
    starts.  A start other than the matcher's best thus wins only when its
    sensor factors explain the images better by more than
    ``ln(p (n − 1) / (1 − p))`` — the graph departs from the thesis's answer on
    evidence, not on the likelihood's noise (a mask that lost half the object
    leaves several poses within a unit of each other).
    """
    p = config.graph.matcher_prior
    if n == 1:
        return np.zeros(1)
    return np.log(np.r_[p, np.full(n - 1, (1.0 - p) / (n - 1))])


def sensor_error(config: InHandConfig, ho: world.Handover, model, rig: templates.InHandRig,
                 G_T_O: gtsam.Pose3) -> float:
    """The whitened error of the graph's sensor factors (no start prior) at the in-hand pose ``G_T_O``."""
    g = build_graph(config, ho, model, rig, G_T_O)
    return g.error(g.initial())


def build_graph(config: InHandConfig, ho: world.Handover, model, rig: templates.InHandRig,
                start: gtsam.Pose3, prior: np.ndarray | None = None) -> Graph:
    """The graph of one start: ``prior`` (6×6) its front-end prior's covariance (None: no prior)."""
    gc = config.graph
    used = set(SENSOR_SETS[config.matcher.sensors])
    g = Graph(model)
    g.insert(X(0), start, meaning="in-hand object pose G_T_O")
    g.insert(G(0), gtsam.Pose3(), meaning="gripper frame (reference)")
    fixed = gtsam.noiseModel.Isotropic.Sigma(6, FIXED_SIGMA)
    g.add(gtsam.PriorFactorPose3(G(0), gtsam.Pose3(), fixed))
    for k, cam in enumerate(rig.cameras):
        mask = ho.masks[cam.name]
        if cam.name not in used or mask is None:
            continue
        view = cam.scaled(config.camera.observed_factor)
        g.insert(C(k + 1), view.G_T_C, meaning=f"{cam.name} pose G_T_C")
        g.add(gtsam.PriorFactorPose3(C(k + 1), view.G_T_C, fixed))
        rays = mask_to_rays(mask, gc.silhouette_sigma, stride=gc.silhouette_stride)
        C_T_G = view.G_T_C.inverse()
        occluders = ([box.at(ho.gap).expressed_in(C_T_G) for box in rig.fingers]
                     if gc.occluders and config.camera.occlude else [])
        g.add(silhouette(C(k + 1), X(0), rays, model, n_samples=gc.silhouette_samples,
                         image=(view.K, view.shape), point_weight=gc.silhouette_point_weight,
                         scale=gc.silhouette_scale, occluders=occluders, faults=gc.mask_faults,
                         fault_radius=gc.fault_radius, fault_margin_px=gc.fault_margin_px,
                         fault_prior=gc.fault_prior, boundary_px=gc.boundary_px))
    for pad in rig.pads:
        if pad.name not in used:
            continue
        try:
            patch = tactile_patch_points(config, ho.depth[pad.name])
        except MeasurementError:  # the pad touches nothing (or only a rim narrower than the erosion)
            continue
        g.add(tactile_patch(G(0), X(0), patch, model, mount=pad.G_T_S(ho.gap)))
    if prior is not None:
        g.add(gtsam.PriorFactorPose3(X(0), start, gtsam.noiseModel.Gaussian.Covariance(prior)))
    return g


def tactile_patch_points(config: InHandConfig, image: TactileDepthImage) -> TactilePatch:
    """A pad's patch as the graph uses it: the contact region eroded by ``graph.patch_erode_px``, the rim that the
    pixel noise (``graph.pixel_noise``) decides dropped, every ``graph.patch_stride``-th pixel, each point with
    σ ``graph.patch_sigma``; MeasurementError when nothing is left."""
    gc = config.graph
    patch = depth_image_to_patch(interior(image, gc.patch_erode_px), gc.pixel_noise, stride=gc.patch_stride)
    return dataclasses.replace(patch, sigma=gc.patch_sigma)


def interior(image: TactileDepthImage, erode_px: int) -> TactileDepthImage:
    """The depth image with its contact region eroded by ``erode_px`` pixels (the rest set to no contact)."""
    if erode_px == 0:
        return image
    keep = ndimage.binary_erosion(image.depth > 0, iterations=erode_px)
    return dataclasses.replace(image, depth=np.where(keep, image.depth, 0.0))
