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
  replaced by a quadratic ridge regression on the depth features of a
  rectangle (:data:`FEATURES`), trained on Algorithm 1's labels (random
  rectangles per training object scored by the worst-case ICP error of a
  beam-down scan of the offset Kinect cloud, offsets drawn from the
  miscalibration prior, σ = 0.15 cm source noise) on objects disjoint from the
  evaluated ones and shipped with the package (:data:`SHIPPED`); at test time
  it ranks random candidates and keeps the best, with non-maximum suppression.
* ``info`` — :func:`information_gain`: the next rectangle maximises the
  expected information the scan adds to the object pose,
  ``log det(I + Lᵀ Ī L)`` with ``Σ = L Lᵀ`` the current covariance of X(0) and
  Ī the whitened proximity-factor information of the predicted scan, averaged
  over sigma points of the current estimate (at the mean alone a beam that
  misses the top face has a zero Jacobian, so edges — which fix the
  position — would look worthless).  Chosen sequentially, fusing each scan.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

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
_JUMP = 0.005  # m: a height step this large between neighbouring path samples is an edge
FEATURES = ("on_fraction", "mean_height", "height_spread", "mean_step", "transitions", "gradient_share",
            "mean_gradient", "tangent_share", "any_transition", "area_fraction", "aspect",
            "normal_share_min", "normal_share_mid", "rank_1", "rank_2", "rank_3", "edge_fraction", "curvature",
            "spread_share")


def _shares(v: np.ndarray) -> np.ndarray:
    """Eigenvalue shares (ascending) of the scatter ``vᵀv`` of rows ``v``; zeros for fewer than two rows."""
    if len(v) < 2:
        return np.zeros(v.shape[1])
    ev = np.linalg.eigvalsh(v.T @ v)
    return ev / max(float(ev.sum()), 1e-12)


def image_derivatives(image: TopImage) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(∂h/∂v, ∂h/∂u, ∇²h)`` of the height image, per pixel."""
    gy, gx = np.gradient(image.height)
    return gy, gx, np.gradient(gx, axis=1) + np.gradient(gy, axis=0)


def features(image: TopImage, box: np.ndarray, rect: Rectangle, min_height: float,
             derivatives: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Depth features of a rectangle's perimeter in the height image (what a scan along it would meet),
    in the order of :data:`FEATURES`.

    On-object fraction, mean and spread of the heights met, mean absolute height
    step, on/off transitions per sample, the smaller eigenvalue share of the
    height-gradient directions met (does the path see surface change in two
    directions?), the mean gradient, the same share for the path's direction at
    the transitions, whether there is any, the area fraction and the aspect
    ratio; then what decides whether ICP can lock the scan: the two smaller
    eigenvalue shares of the surface normals met (normal variation), the three
    smallest eigenvalues (log, relative to the largest) of the point-to-plane
    information ``Σ [p × n, n]ᵀ[p × n, n]`` of the path's surface points
    (rotations scaled by the rectangle's size: which motions the geometry
    fixes), the fraction of samples at a height edge (≥ 5 mm step), the mean
    absolute curvature (Laplacian of the height) and the smaller share of the
    on-object samples' planar spread.  ``derivatives`` is
    :func:`image_derivatives` of the image when the caller scores many rectangles of one image.
    """
    pts = rect.perimeter(1.0)
    hts = image.sample(pts)
    on = hts > min_height
    gy, gx, laplacian = image_derivatives(image) if derivatives is None else derivatives
    q = np.clip(np.floor(pts).astype(int), 0, np.array(image.shape)[::-1] - 1)
    g = np.column_stack([gx[q[:, 1], q[:, 0]], gy[q[:, 1], q[:, 0]]])
    trans = np.flatnonzero(on != np.roll(on, 1))
    tangent = np.roll(pts, -1, axis=0) - pts
    box_area = (box[2] - box[0]) * (box[3] - box[1])
    scale = max(float(hts.max()), 1e-3)
    base = [on.mean(), hts[on].mean() / scale if on.any() else 0.0, hts[on].std() / scale if on.any() else 0.0,
            np.abs(np.diff(hts)).mean() / scale, len(trans) / len(pts), _shares(g[on])[0] if on.sum() > 1 else 0.0,
            np.linalg.norm(g[on], axis=1).mean() if on.any() else 0.0, _shares(tangent[trans])[0],
            len(trans) > 0, rect.area / box_area, max(rect.w, rect.h) / min(rect.w, rect.h)]
    # surface normals of the height image (slopes per metre), where the path is on the object
    slope = g[on] / image.pitch
    normals = np.column_stack([-slope, np.ones(len(slope))])
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    xy = image.to_table(pts[on])
    p = np.column_stack([xy, hts[on]])
    p = p - p.mean(axis=0) if len(p) else p
    length = 0.5 * np.hypot(rect.w, rect.h) * image.pitch
    rows = np.hstack([np.cross(p, normals) / max(length, 1e-6), normals])
    rank = np.full(3, -12.0)
    if len(rows) >= 2:
        ev = np.linalg.eigvalsh(rows.T @ rows)
        rank = np.log(np.maximum(ev[:3], 1e-12 * ev[-1]) / max(ev[-1], 1e-12))
    lap = np.abs(laplacian[q[:, 1], q[:, 0]]) / image.pitch
    steps = np.abs(np.diff(np.append(hts, hts[0]))) >= _JUMP
    ns = _shares(normals) if len(normals) > 1 else np.zeros(3)
    extra = [ns[0], ns[1], *rank, steps.mean(), lap[on].mean() if on.any() else 0.0,
             _shares(xy - xy.mean(axis=0))[0] if len(xy) > 1 else 0.0]
    return np.array(base + extra, dtype=float)


def offset_poses(config: PretouchConfig, world: world_mod.ObjectWorld, rng: np.random.Generator, n: int
                 ) -> list[gtsam.Pose3]:
    """Algorithm 1's random offsets ΔK, drawn from the miscalibration the scans must recover:
    ``ΔK = W_T_C⁰ · Exp(ξ) · (W_T_C⁰)⁻¹``, ξ ~ N(0, diag(σ_rot², σ_t²)) (``kinect.miscalibration_*``) — the
    motion that carries the nominally placed cloud onto the true scene under such an extrinsic error."""
    k = config.kinect
    out = []
    for _ in range(n):
        xi = np.concatenate([rng.normal(0.0, k.miscalibration_rotation, 3),
                             rng.normal(0.0, k.miscalibration_translation, 3)])
        out.append(world.W_T_C_nominal.compose(se3.expmap(xi)).compose(world.W_T_C_nominal.inverse()))
    return out


def algorithm1_score(config: PretouchConfig, world: world_mod.ObjectWorld, rect: Rectangle,
                     rng: np.random.Generator) -> float:
    """Algorithm 1's label: the worst (largest) ICP alignment error over ``learned.train_trials`` random offsets.

    The target is the Kinect cloud near the perimeter (lines 6–8, ``icp.band``); each
    trial offsets the cloud by ΔK (:func:`offset_poses`), simulates the noiseless
    pre-touch scan of the offset cloud along the perimeter — the beam runs down, so
    each of the ``tof.samples`` perimeter samples returns the highest point of the
    offset cloud under it, as the ToF sensor does at test time — adds N(0, σ²) and
    scores the ICP by the mean distance between its alignment of the source and the
    true one (lines 9–24).
    """
    lc = config.learned
    target = kinect_region(config, world, rect)
    uv = rect.perimeter(2.0 * (rect.w + rect.h) / config.tof.samples)
    image = world.image
    worst = 0.0
    for offset in offset_poses(config, world, rng, lc.train_trials):
        moved = TopImage.from_points(se3.transform_points(offset, world.K_W), image.origin, image.pitch, image.shape)
        h = moved.sample(uv)
        on = h > config.image.min_height
        source = np.column_stack([image.to_table(uv[on]), h[on]]) + rng.normal(0.0, lc.label_sigma, (int(on.sum()), 3))
        try:
            T, _ = thesis_icp(config, source, target)
        except EstimationError:
            return float(4.0 * config.kinect.miscalibration_translation * np.sqrt(3.0))  # nothing to match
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
        grad = image_derivatives(w.image)
        for rect in random_rectangles(rng, w.box, config.learned.train_rectangles, w.image.shape):
            F.append(features(w.image, w.box, rect, config.image.min_height, grad))
            y.append(algorithm1_score(config, w, rect, rng))
    return np.array(F), np.array(y)


#: The scorer shipped with the package, trained by :func:`save_scorer` on the default configuration
#: (``python -c "from manipgraph.scenarios.pretouch import proposals; proposals.save_scorer()"``).
SHIPPED = Path(__file__).with_name("learned_scorer.npz")


def fingerprint(config: PretouchConfig) -> str:
    """What the labels and features depend on (the Kinect, ToF, image, ICP and training settings), hashed.  The
    Kinect-cloud ICP's noise model and restarts are left out: the labels never use the object's Kinect pose."""
    text = config.model_dump_json(include={"kinect", "tof", "image", "icp", "learned"},
                                  exclude={"kinect": {"icp_noise", "icp_restarts", "restart_improvement"}})
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def save_scorer(config: PretouchConfig | None = None, path: Path = SHIPPED) -> LearnedScorer:
    """Train on ``config``'s training objects (default configuration: the shipped scorer) and write it."""
    config = PretouchConfig() if config is None else config
    scorer = LearnedScorer.fit(*training_set(config), config.learned.ridge)
    np.savez(path, mean=scorer.mean, scale=scorer.scale, beta=scorer.beta, n_labels=scorer.n_labels,
             fingerprint=fingerprint(config))
    return scorer


@lru_cache(maxsize=4)
def trained_scorer(config: PretouchConfig) -> LearnedScorer:
    """The scorer for ``config``: the shipped one when it was trained on the same settings, else trained here
    once per process (the training objects are never evaluated)."""
    if SHIPPED.exists():
        with np.load(SHIPPED) as z:
            if str(z["fingerprint"]) == fingerprint(config):
                return LearnedScorer(z["mean"], z["scale"], z["beta"], int(z["n_labels"]))
    F, y = training_set(config)
    return LearnedScorer.fit(F, y, config.learned.ridge)


def learned(config: PretouchConfig, world: world_mod.ObjectWorld, rng: np.random.Generator, n: int
            ) -> list[Rectangle]:
    """The ``n`` best-scored random candidates, no two overlapping by more than IoU 0.5."""
    scorer = trained_scorer(config)
    cands = random_rectangles(rng, world.box, config.learned.candidates, world.image.shape)
    grad = image_derivatives(world.image)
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
def sigma_points(W_T_O: gtsam.Pose3, covariance: np.ndarray, mode: str, directions: int = 6
                 ) -> list[gtsam.Pose3]:
    """The mean and, for 'unscented', the poses ±1σ along the ``directions`` largest principal directions of
    ``covariance``."""
    if mode == "mean":
        return [W_T_O]
    vals, vecs = np.linalg.eigh(covariance)
    out = [W_T_O]
    for k in np.argsort(vals)[::-1][:directions]:
        for s in (1.0, -1.0):
            out.append(W_T_O.retract(s * np.sqrt(max(vals[k], 0.0)) * vecs[:, k]))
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
                     covariance: np.ndarray, mode: str = "unscented", directions: int = 6) -> float:
    """``log det(I + Lᵀ Ī L)``: the nats a scan's proximity rows add to the object pose X(0).

    Ī is the Gauss–Newton information ``AᵀA / σ²`` of the proximity-range rows
    with respect to X(0) (right perturbation): a hit row is ``d(p_O)``, with
    ``∂d/∂ξ = [∇d × p_O, −∇d]``; a free-space row is the hinge ``max(0, −d)``,
    the same row negated where the sample is inside the object and zero
    elsewhere — the rows of :func:`manipgraph.factors.proximity.proximity_range`,
    evaluated in one pass.  Ī is averaged over :func:`sigma_points` of the
    current estimate; ``Σ = L Lᵀ`` is the current covariance of X(0).
    """
    return float(information_gains(model, [(hits_W, free_W)], sigma, W_T_O, covariance, mode, directions)[0])


def information_gains(model, rows: list[tuple[np.ndarray, np.ndarray]], sigma: float, W_T_O: gtsam.Pose3,
                      covariance: np.ndarray, mode: str = "unscented", directions: int = 6) -> np.ndarray:
    """:func:`information_gain` of several scans' ``(hits_W, free_W)`` at once: one SDF query for all of them
    at every sigma point, the per-scan information summed by segment."""
    L = np.linalg.cholesky(covariance)
    points = sigma_points(W_T_O, covariance, mode, directions)
    pts = np.concatenate([p for hits, free in rows for p in (hits, free)])
    free = np.concatenate([np.r_[np.zeros(len(h), bool), np.ones(len(f), bool)] for h, f in rows])
    starts = np.cumsum([0] + [len(h) + len(f) for h, f in rows[:-1]])
    p_O = np.concatenate([se3.inverse_transform_points(pose, pts) for pose in points])
    d, grad = model.sdf_and_gradient(p_O)
    weight = np.where(np.tile(free, len(points)), np.where(d < 0.0, -1.0, 0.0), 1.0)
    J = (weight[:, None] * np.hstack([np.cross(grad, p_O), -grad])).reshape(len(points), len(pts), 6)
    info = np.stack([(lambda a: a.T @ a)(J[:, i:j].reshape(-1, 6)) for i, j in zip(starts, [*starts[1:], len(pts)])])
    info /= sigma ** 2 * len(points)
    return np.linalg.slogdet(np.eye(6) + L.T @ info @ L)[1]


def next_info_rectangle(config: PretouchConfig, world: world_mod.ObjectWorld, graph: ScanGraph,
                        candidates: list[Rectangle]) -> tuple[Rectangle, float]:
    """The candidate whose predicted scan (noise-free, at the current estimate) gains the most information.

    All candidates' scans are predicted in one ray cast and scored in one SDF query
    (:func:`information_gains`); a candidate whose predicted scan misses the object gains nothing."""
    W_T_O, cov = graph.object_estimate()
    predicted = world_mod.predicted_scans(config, world, candidates, W_T_O)
    seen = [i for i, scan in enumerate(predicted) if scan is not None]
    if not seen:
        return candidates[0], -np.inf
    rows = [scan_rows_points(predicted[i], config.graph.free_samples) for i in seen]
    gains = information_gains(graph.model, [(h, f) for h, f, _ in rows], rows[0][2], W_T_O, cov,
                              config.info.sigma_points, config.info.sigma_directions)
    best = int(np.argmax(gains))
    return candidates[seen[best]], float(gains[best])
