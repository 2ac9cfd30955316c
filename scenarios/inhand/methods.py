"""The in-hand pose estimators compared on the same handovers (the in-hand RGB+GelSight paper, §VI).

* :func:`template` — the thesis's method: the shipped autoencoders (or PCA),
  mean cosine similarity over the sensors of the chosen set, the best of the
  coarse bank (5 mm / 5°), then the fine search (1 mm / 1°) around it, rendered
  on demand (:class:`manipgraph.frontends.template.TemplateMatcher`).
* :func:`graph` — the matcher's coarse top-k (non-maximum suppressed) as
  starts; per start one factor graph over the in-hand pose ``X(0) = G_T_O``
  (frame G = the gripper): a silhouette factor per palm camera that sees the
  object (SilRef's ray–point loss on the full-resolution mask), a
  tactile-patch factor per GelSight pad in contact, each at its pad pose from
  the gripper's kinematics at the measured opening (the grasp geometry: both
  pads' surfaces bound the object from either side), cameras and gripper held
  by tight priors (known mounts), and the start itself as a front-end pose
  prior with the template grid cell's covariance (``graph.start_prior``).
  Solved by Levenberg–Marquardt; the start
  with the smallest whitened error wins; its marginal covariance is reported.
"""

from __future__ import annotations

import time
from functools import lru_cache
from typing import NamedTuple

import gtsam
import numpy as np
from gtsam.symbol_shorthand import C, G, X

from manipgraph import objects
from manipgraph.errors import EstimationError, FactorError, MeasurementError
from manipgraph.estimators import BatchSmoother
from manipgraph.estimators.estimate import Report
from manipgraph.factors import silhouette, tactile_patch
from manipgraph.frontends.silhouette import mask_to_rays
from manipgraph.frontends.tactile import depth_image_to_patch
from manipgraph.frontends.template import TemplateMatcher, downsample, load_encoders, pca_encoders
from manipgraph.graph import Graph
from manipgraph.scenarios.inhand import world
from manipgraph.scenarios.inhand.config import SENSOR_SETS, InHandConfig
from manipgraph.sim import templates

FIXED_SIGMA = 1e-6  # m / rad: camera mounts and the gripper frame are known


@lru_cache(maxsize=2)
def _bank(config_json: str):
    config = InHandConfig.model_validate_json(config_json)
    name, fam = world.FAMILIES[config.series]
    t0 = time.perf_counter()
    bank = templates.build_bank(objects.get(name), world.config_rig(config), fam, world.grid(config))
    return bank, time.perf_counter() - t0


def _bank_config(config: InHandConfig) -> str:
    """The parts of the config the bank depends on (so ablations and noise settings share one bank)."""
    keep = {"series": config.series, "camera": config.camera.model_dump(), "gelsight": {
        "rows": config.gelsight.rows, "cols": config.gelsight.cols},
        "handover": config.handover.model_dump(), "matcher": config.matcher.model_dump(exclude={"sensors"})}
    return InHandConfig.model_validate(keep).model_dump_json()


def bank_and_build_time(config: InHandConfig):
    return _bank(_bank_config(config))


@lru_cache(maxsize=4)
def _matcher(bank_json: str, encoder: str, sensors: str) -> TemplateMatcher:
    config = InHandConfig.model_validate_json(bank_json)
    bank, _ = _bank(bank_json)
    enc = load_encoders() if encoder == "learned" else pca_encoders(bank)
    name = world.FAMILIES[config.series][0]
    return TemplateMatcher(bank, enc, objects.get(name).symmetry, sensors=SENSOR_SETS[sensors])


def matcher(config: InHandConfig) -> TemplateMatcher:
    return _matcher(_bank_config(config), config.matcher.encoder, config.matcher.sensors)


@lru_cache(maxsize=2)
def _renderer(bank_json: str):
    config = InHandConfig.model_validate_json(bank_json)
    name, fam = world.FAMILIES[config.series]
    return templates.bank_renderer(objects.get(name), world.config_rig(config), fam)


def observation(config: InHandConfig, ho: world.Handover) -> dict:
    """The handover's images at the template resolution (masks block-averaged)."""
    obs = {}
    for name, mask in ho.masks.items():
        obs[name] = None if mask is None else downsample(mask, config.camera.observed_factor)
    obs.update(ho.depth)
    return obs


def template(config: InHandConfig, ho: world.Handover) -> gtsam.Pose3:
    m = config.matcher
    best = matcher(config).match(observation(config, ho), k=1, refine=_renderer(_bank_config(config)),
                                 fine_steps=(m.fine_angle, m.fine_length, m.fine_length, m.fine_penetration),
                                 fine_window=m.fine_window, passes=m.fine_passes)[0]
    return best.M_T_O


class Solution(NamedTuple):
    """The graph method's answer: the in-hand pose, its 6×6 body-frame covariance, the index of the winning start
    (−1: every start failed) and the winning solve's report (None then)."""

    G_T_O: gtsam.Pose3
    covariance: np.ndarray
    start: int
    report: Report | None


def graph(config: InHandConfig, ho: world.Handover) -> Solution:
    """The best of the graph solves from the matcher's top-k (:func:`best_start`)."""
    hyps = matcher(config).match(observation(config, ho), k=config.graph.hypotheses)
    model = objects.get(world.FAMILIES[config.series][0])
    return best_start(config, ho, model, world.config_rig(config), [h.M_T_O for h in hyps],
                      [h.measurement.covariance for h in hyps] if config.graph.start_prior else None,
                      fallback=hyps[0].measurement.covariance)


def best_start(config: InHandConfig, ho: world.Handover, model, rig: templates.InHandRig,
               starts: list[gtsam.Pose3], covariances: list[np.ndarray] | None = None,
               fallback: np.ndarray | None = None) -> Solution:
    """One graph solved from each start; the solution with the smallest whitened error (its covariance, index
    and report).

    With ``covariances``, each start is also a front-end pose prior on ``X(0)``
    with that covariance (the template grid cell's): the silhouettes alone do
    not hold the slide along the bar when a camera sees the bar's end leave
    its image, and LM could otherwise wander 20 mm along it from a 2 mm start.

    A start from which the solve fails (e.g. an iterate at which a camera sees
    none of the object's samples) is dropped; when every start fails the
    first start is returned with the ``fallback`` covariance (index −1), or
    EstimationError is raised without one.
    """
    best = None
    for i, start in enumerate(starts):
        g = build_graph(config, ho, model, rig, start)
        if covariances is not None:
            g.add(gtsam.PriorFactorPose3(X(0), start, gtsam.noiseModel.Gaussian.Covariance(covariances[i])))
        try:
            est = BatchSmoother("lm", max_iterations=config.graph.max_iterations).solve(g)
            err = g.factor_graph().error(est.values())
            if best is None or err < best[0]:
                best = (err, Solution(est.pose(X(0)), est.covariance(X(0)), i, est.report()))
        except (FactorError, EstimationError):
            continue
    if best is None:
        if fallback is None:
            raise EstimationError(f"inhand graph: the solve failed from all {len(starts)} starts")
        return Solution(starts[0], fallback, -1, None)
    return best[1]


def build_graph(config: InHandConfig, ho: world.Handover, model, rig: templates.InHandRig,
                start: gtsam.Pose3) -> Graph:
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
        g.add(silhouette(C(k + 1), X(0), rays, model, n_samples=gc.silhouette_samples,
                         image=(view.K, view.shape)))
    for pad in rig.pads:
        if pad.name not in used:
            continue
        try:
            patch = depth_image_to_patch(ho.depth[pad.name], gc.patch_sigma, stride=gc.patch_stride)
        except MeasurementError:  # the pad touches nothing
            continue
        g.add(tactile_patch(G(0), X(0), patch, model, mount=pad.G_T_S(ho.gap)))
    return g

