"""Where to scan: the four region proposal methods (pre-touch Rubik's cube thesis, §§5.2–5.3).

Every method returns rectangles ``[x, y, w, h, θ]`` in the object's top-down
height image (:class:`manipgraph.sim.scans.TopImage`), best first.

* ``random`` — Algorithm 1's constraints: IoU ≥ 15 % with the object's
  bounding rectangle, area 10–50 % of it (§5.4.1: "constrained in a fashion
  similar to those produced by the label generation process").
* ``narf`` — :func:`narf`, a surrogate of the thesis's NARF proposal (§5.2.2)
  on the height image, step by step as the thesis lists them: support size
  ``σ = 2·√(size·0.1/π)``; border extraction (height jumps, object side
  only); interest score = how much the dominant directions of surface change
  around a point differ (the smaller eigenvalue of the height gradient's
  structure tensor over the support, borders included), non-maximum
  suppression within σ/2; a 20-beam asterisk descriptor (mean absolute
  height change along each beam of length σ/2); a rectangle with a corner at
  the interest point, its first side along the largest element, its second
  along the larger of the two perpendicular ones, side lengths in the ratio
  of those elements (clipped to 1:3) and area half the bounding rectangle's;
  confidence = the sum of the two elements.  The real NARF works on a
  perspective range image with a normal-aligned patch per point; this
  surrogate keeps its logic, not its code.
* ``learned`` — :class:`LearnedScorer`: the thesis's deep proposal network
  replaced by a quadratic ridge regression on eleven depth features of a
  rectangle, trained on Algorithm 1's labels (random rectangles per training
  object scored by the worst-case ICP error over random offsets with
  σ = 0.15 cm source noise) on objects disjoint from the evaluated ones; at
  test time it ranks random candidates and keeps the best, with non-maximum
  suppression.
* ``info`` — :func:`information_gain`: the next rectangle maximises the
  expected information the scan adds to the object pose,
  ``log det(I + Lᵀ Ī L)`` with ``Σ = L Lᵀ`` the current covariance of X(0) and
  Ī the whitened proximity-factor information of the predicted scan, averaged
  over sigma points of the current estimate (at the mean alone a beam that
  misses the top face has a zero Jacobian, so edges — which fix the
  position — would look worthless).  Chosen sequentially, fusing each scan.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.factors.proximity import free_space_samples
from manipgraph.scenarios.pretouch import world as world_mod
from manipgraph.scenarios.pretouch.config import PretouchConfig
from manipgraph.scenarios.pretouch.methods import ScanGraph, kinect_region, thesis_icp
from manipgraph.sim.scans import Rectangle, TopImage, clip_convex, polygon_area, random_rectangles

_ASTERISK = 20  # beams of the NARF descriptor
_MAX_ASPECT = 3.0
_NMS_IOU = 0.5


# ---------------------------------------------------------------------------------------------- random
def random_proposals(config: PretouchConfig, world: world_mod.ObjectWorld, rng: np.random.Generator, n: int
                     ) -> list[Rectangle]:
    return random_rectangles(rng, world.box, n, world.image.shape)


# ---------------------------------------------------------------------------------------------- NARF surrogate
def support_size(image: TopImage, box: np.ndarray) -> float:
    """§5.2.2's ``σ = 2·√(size·0.1/π)`` in pixels, ``size`` the bounding rectangle's area."""
    return float(2.0 * np.sqrt((box[2] - box[0]) * (box[3] - box[1]) * 0.1 / np.pi))


def _box_filter(a: np.ndarray, radius: int) -> np.ndarray:
    """Mean over a (2r+1)² window (zero padding), by cumulative sums."""
    k = 2 * radius + 1
    c = np.pad(np.pad(a, radius).cumsum(0).cumsum(1), ((1, 0), (1, 0)))
    return (c[k:, k:] - c[:-k, k:] - c[k:, :-k] + c[:-k, :-k]) / k ** 2


def narf(config: PretouchConfig, world: world_mod.ObjectWorld, n: int, *, border_jump: float = 0.01,
         max_points: int = 40) -> list[Rectangle]:
    """The ``n`` most confident NARF-style rectangles (see the module docstring)."""
    image, box = world.image, world.box
    h = image.height
    on = image.object_mask(config.image.min_height)
    sigma = support_size(image, box)
    gy, gx = np.gradient(h)
    # borders: a jump larger than border_jump to a neighbour; kept on the object (higher) side only
    jump = np.zeros_like(on)
    for axis in (0, 1):
        for shift in (1, -1):
            jump |= (h - np.roll(h, shift, axis=axis)) > border_jump
    border = jump & on
    # structure tensor of the change directions over the support (borders weigh as full jumps)
    w = np.where(border, 1.0, 0.0) + np.hypot(gx, gy) / image.pitch
    theta = np.arctan2(gy, gx)
    ux, uy = w * np.cos(theta), w * np.sin(theta)
    r = max(1, int(round(sigma / 2.0)))
    sxx, syy, sxy = (_box_filter(a, r) for a in (ux * ux, uy * uy, ux * uy))
    tr, det = sxx + syy, sxx * syy - sxy ** 2
    score = np.where(on, tr / 2.0 - np.sqrt(np.maximum(tr ** 2 / 4.0 - det, 0.0)), 0.0)
    # non-maximum suppression within σ/2
    peaks = []
    order = np.argsort(score, axis=None)[::-1]
    taken = np.zeros_like(on)
    for idx in order[: 50 * max_points]:
        v, u = np.unravel_index(idx, score.shape)
        if score[v, u] <= 0 or taken[v, u]:
            continue
        peaks.append((u + 0.5, v + 0.5))
        taken[max(0, v - r):v + r + 1, max(0, u - r):u + r + 1] = True
        if len(peaks) == max_points:
            break
    half_area = 0.5 * (box[2] - box[0]) * (box[3] - box[1])
    angles = np.arange(_ASTERISK) * 2.0 * np.pi / _ASTERISK
    steps = np.arange(1, max(2, int(round(sigma / 2.0))) + 1)
    out = []
    for p in peaks:
        beams = p + steps[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[:, None, :]
        heights = image.sample(beams.reshape(-1, 2)).reshape(_ASTERISK, len(steps))
        start = image.sample(np.array([p]))[0]
        desc = np.abs(np.diff(np.column_stack([np.full(_ASTERISK, start), heights]), axis=1)).mean(axis=1)
        k1 = int(np.argmax(desc))
        quarter = _ASTERISK // 4
        k2 = max(((k1 + quarter) % _ASTERISK, (k1 - quarter) % _ASTERISK), key=lambda k: desc[k])
        ratio = np.clip(desc[k1] / max(desc[k2], 1e-12), 1.0 / _MAX_ASPECT, _MAX_ASPECT)
        a, b = np.sqrt(half_area * ratio), np.sqrt(half_area / ratio)
        u1 = np.array([np.cos(angles[k1]), np.sin(angles[k1])])
        u2 = np.array([np.cos(angles[k2]), np.sin(angles[k2])])
        centre = np.asarray(p) + 0.5 * (a * u1 + b * u2)
        rect = Rectangle(centre[0], centre[1], a, b, float(np.arctan2(u1[1], u1[0])))
        try:
            rect.check_inside(image.shape)
        except MeasurementError:
            continue
        out.append((float(desc[k1] + desc[k2]), rect))
    out.sort(key=lambda item: -item[0])
    if not out:
        raise EstimationError(f"{world.name}: the NARF surrogate found no interest point with a rectangle in the image")
    return [rect for _, rect in out[:n]]


# ---------------------------------------------------------------------------------------------- learned
def features(image: TopImage, box: np.ndarray, rect: Rectangle, min_height: float,
             gradient: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Eleven depth features of a rectangle's perimeter in the height image (what a scan along it would meet).

    On-object fraction, mean and spread of the heights met, mean absolute height
    step, on/off transitions per unit length, the two eigenvalue shares of the
    height-gradient directions met (does the path see surface change in two
    directions?), the same for the path's direction at the transitions, the
    area fraction and the aspect ratio.  ``gradient`` is ``np.gradient(image.height)`` when the caller
    scores many rectangles of one image.
    """
    pts = rect.perimeter(1.0)
    hts = image.sample(pts)
    on = hts > min_height
    gy, gx = np.gradient(image.height) if gradient is None else gradient
    q = np.clip(np.floor(pts).astype(int), 0, np.array(image.shape)[::-1] - 1)
    g = np.column_stack([gx[q[:, 1], q[:, 0]], gy[q[:, 1], q[:, 0]]])
    trans = np.flatnonzero(on != np.roll(on, 1))
    tangent = np.roll(pts, -1, axis=0) - pts

    def shares(v: np.ndarray) -> float:
        if len(v) < 2:
            return 0.0
        ev = np.linalg.eigvalsh(v.T @ v)
        return float(ev[0] / max(ev.sum(), 1e-12))

    box_area = (box[2] - box[0]) * (box[3] - box[1])
    scale = max(float(hts.max()), 1e-3)
    return np.array([
        on.mean(), hts[on].mean() / scale if on.any() else 0.0, hts[on].std() / scale if on.any() else 0.0,
        np.abs(np.diff(hts)).mean() / scale, len(trans) / len(pts), shares(g[on]) if on.sum() > 1 else 0.0,
        np.linalg.norm(g[on], axis=1).mean() if on.any() else 0.0, shares(tangent[trans]),
        len(trans) > 0, rect.area / box_area, max(rect.w, rect.h) / min(rect.w, rect.h)], dtype=float)


def algorithm1_score(config: PretouchConfig, world: world_mod.ObjectWorld, rect: Rectangle,
                     rng: np.random.Generator) -> float:
    """Algorithm 1's label: the worst (largest) ICP alignment error over ``train_trials`` random offsets.

    The target is the Kinect cloud near the perimeter (lines 6–8); each trial offsets
    the cloud by a random rigid motion, takes the offset cloud's points on the
    perimeter as the source, adds N(0, σ²) and scores the ICP by the mean distance
    between its alignment of the source and the true one (lines 9–24).
    """
    lc = config.learned
    target = kinect_region(config, world, rect)
    K_W = world.K_W
    worst = 0.0
    for _ in range(lc.train_trials):
        offset = gtsam.Pose3(gtsam.Rot3.RzRyRx(*rng.uniform(-lc.offset_rotation, lc.offset_rotation, 3)),
                             rng.uniform(-lc.offset_translation, lc.offset_translation, 3))
        moved = se3.transform_points(offset, K_W)
        on_band = 0.5 * config.icp.band / world.image.pitch  # "onPerimeter": half the target's band
        on = rect.distance_to_perimeter(world.image.to_pixels(moved[:, :2])) <= on_band
        source = moved[on] + rng.normal(0.0, lc.label_sigma, (int(on.sum()), 3))
        try:
            T, _ = thesis_icp(config, source, target)
        except EstimationError:
            return float(lc.offset_translation * 4.0)  # nothing to match: as bad as an offset gets
        aligned, truth = se3.transform_points(T, source), se3.transform_points(offset.inverse(), source)
        worst = max(worst, float(np.mean(np.linalg.norm(aligned - truth, axis=1))))
    return worst


@dataclass(frozen=True)
class LearnedScorer:
    """Quadratic ridge regression ``log score ≈ φ(f)ᵀ β`` on standardised features (lower: better region)."""

    mean: np.ndarray
    scale: np.ndarray
    beta: np.ndarray
    n_labels: int

    @staticmethod
    def expand(z: np.ndarray) -> np.ndarray:
        z = np.atleast_2d(z)
        return np.hstack([np.ones((len(z), 1)), z, z ** 2])

    def predict(self, f: np.ndarray) -> np.ndarray:
        return self.expand((np.atleast_2d(f) - self.mean) / self.scale) @ self.beta

    @classmethod
    def fit(cls, F: np.ndarray, y: np.ndarray, ridge: float) -> LearnedScorer:
        mean, scale = F.mean(axis=0), np.maximum(F.std(axis=0), 1e-9)
        A = cls.expand((F - mean) / scale)
        penalty = ridge * np.eye(A.shape[1])
        penalty[0, 0] = 0.0
        beta = np.linalg.solve(A.T @ A + penalty, A.T @ np.log(np.maximum(y, 1e-6)))
        return cls(mean, scale, beta, len(y))


def training_set(config: PretouchConfig, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Features and Algorithm 1 labels of random rectangles on every training object (one random world each)."""
    F, y = [], []
    for i, name in enumerate(config.learned.train_objects):
        rng = np.random.default_rng([seed, i])
        w = world_mod.build(config, name, rng)
        grad = np.gradient(w.image.height)
        for rect in random_rectangles(rng, w.box, config.learned.train_rectangles, w.image.shape):
            F.append(features(w.image, w.box, rect, config.image.min_height, grad))
            y.append(algorithm1_score(config, w, rect, rng))
    return np.array(F), np.array(y)


@lru_cache(maxsize=4)
def trained_scorer(config: PretouchConfig) -> LearnedScorer:
    """The scorer trained once per process and configuration (the training objects are never evaluated)."""
    F, y = training_set(config)
    return LearnedScorer.fit(F, y, config.learned.ridge)


def learned(config: PretouchConfig, world: world_mod.ObjectWorld, rng: np.random.Generator, n: int
            ) -> list[Rectangle]:
    """The ``n`` best-scored random candidates, no two overlapping by more than IoU 0.5."""
    scorer = trained_scorer(config)
    cands = random_rectangles(rng, world.box, config.learned.candidates, world.image.shape)
    grad = np.gradient(world.image.height)
    pred = scorer.predict(np.array([features(world.image, world.box, r, config.image.min_height, grad)
                                    for r in cands]))
    chosen: list[Rectangle] = []
    for i in np.argsort(pred):
        r = cands[i]
        if all(rect_iou(r, c) <= _NMS_IOU for c in chosen):
            chosen.append(r)
        if len(chosen) == n:
            break
    return chosen


def rect_iou(a: Rectangle, b: Rectangle) -> float:
    """IoU of two rotated rectangles."""
    inter = polygon_area(clip_convex(a.corners(), b.corners()))
    return inter / (a.area + b.area - inter)


# ---------------------------------------------------------------------------------------------- info
def sigma_points(W_T_O: gtsam.Pose3, covariance: np.ndarray, mode: str) -> list[gtsam.Pose3]:
    """The mean and, for 'unscented', the poses ±1σ along each principal direction of ``covariance``."""
    if mode == "mean":
        return [W_T_O]
    vals, vecs = np.linalg.eigh(covariance)
    out = [W_T_O]
    for lam, v in zip(vals, vecs.T):
        for s in (1.0, -1.0):
            out.append(W_T_O.retract(s * np.sqrt(max(lam, 0.0)) * v))
    return out


def scan_rows_points(scan, free_samples: int) -> tuple[np.ndarray, np.ndarray, float]:
    """``(hits_W, free_W, σ)``: the points of a scan's proximity-range rows (G(0) = the table frame W).

    The same points as :func:`manipgraph.factors.proximity.proximity_range` builds
    (hits, then ``free_samples`` free-space points per beam with its default gap).
    """
    hits, free = [], []
    for beams in (scan.beams, scan.table):
        if beams is None:
            continue
        r = beams.returned
        hits.append(beams.origin_S[r] + beams.range[r, None] * beams.direction_S[r])
        if free_samples:
            free.append(free_space_samples(beams, free_samples, 3.0 * beams.sigma))
    return (np.concatenate(hits), np.concatenate(free) if free else np.zeros((0, 3)), scan.beams.sigma)


def information_gain(model, hits_W: np.ndarray, free_W: np.ndarray, sigma: float, W_T_O: gtsam.Pose3,
                     covariance: np.ndarray, mode: str = "unscented") -> float:
    """``log det(I + Lᵀ Ī L)``: the nats a scan's proximity rows add to the object pose X(0).

    Ī is the Gauss–Newton information ``AᵀA / σ²`` of the proximity-range rows
    with respect to X(0) (right perturbation): a hit row is ``d(p_O)``, with
    ``∂d/∂ξ = [∇d × p_O, −∇d]``; a free-space row is the hinge ``max(0, −d)``,
    the same row negated where the sample is inside the object and zero
    elsewhere — the rows of :func:`manipgraph.factors.proximity.proximity_range`,
    evaluated in one pass.  Ī is averaged over :func:`sigma_points` of the
    current estimate; ``Σ = L Lᵀ`` is the current covariance of X(0).
    """
    L = np.linalg.cholesky(covariance)
    points = sigma_points(W_T_O, covariance, mode)
    pts = np.concatenate([hits_W, free_W])
    p_O = np.concatenate([se3.inverse_transform_points(pose, pts) for pose in points])
    d, grad = model.sdf_and_gradient(p_O)
    weight = np.ones((len(points), len(pts)))
    weight[:, len(hits_W):] = np.where(d.reshape(weight.shape)[:, len(hits_W):] < 0.0, -1.0, 0.0)
    rows = weight.reshape(-1, 1) * np.hstack([np.cross(grad, p_O), -grad])
    info = rows.T @ rows / (sigma ** 2 * len(points))
    return float(np.linalg.slogdet(np.eye(6) + L.T @ info @ L)[1])


def next_info_rectangle(config: PretouchConfig, world: world_mod.ObjectWorld, graph: ScanGraph,
                        candidates: list[Rectangle]) -> tuple[Rectangle, float]:
    """The candidate whose predicted scan (noise-free, at the current estimate) gains the most information."""
    W_T_O, cov = graph.object_estimate()
    best, best_gain = candidates[0], -np.inf
    for rect in candidates:
        try:
            predicted = world_mod.scan_rectangle(config, world, rect, None, W_T_O=W_T_O)
        except MeasurementError:
            continue  # the predicted scan misses the object: no information
        hits, free, sigma = scan_rows_points(predicted, config.graph.free_samples)
        gain = information_gain(graph.model, hits, free, sigma, W_T_O, cov, config.info.sigma_points)
        if gain > best_gain:
            best, best_gain = rect, gain
    return best, float(best_gain)
