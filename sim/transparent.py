"""Transparent objects seen by a camera and held by a tactile hand: SilRef's data, simulated.

SilRef refines the pose of transparent containers from detection silhouettes plus
either the contacts of a 13-pad four-finger hand (its Tracebot in-gripper data) or
the supporting table (KeyPose).  This module produces that data for any object
model, with the failure modes the paper reports:

* :func:`grasp` closes the four fingers of :func:`manipgraph.robots.hands.four_finger_hand`
  on the object (each tendon-coupled finger flexes until one of its three pads meets
  the surface) and reads one contact point per touching pad, the palm included
  (point-contact pads at the mounts of :func:`~manipgraph.robots.hands.four_finger_contacts`);
  :func:`parallel_grasp` is the coplanar case of SilRef eq. 3: two jaws closing along x.
* :func:`hand_occluders` — the phalanges and the palm as boxes, for occlusion in the images.
* :func:`render_view` — one camera image of the object behind the hand: the visible
  silhouette (fingers occlude it), the unoccluded one (what a detector that ignores the
  fingers returns) and the *transparent* depth image: object pixels return what lies
  behind them (hand, background plane), except sparse returns near the silhouette's
  edge, where refraction and specular highlights give a hit, biased away from the camera.
* :func:`sam2_like` and :func:`yolo_like` — the paper's two detectors as mask-noise
  models: SAM2 a 1–2 px dilation or erosion with jagged boundaries, and now and then a propagation
  failure (:func:`sam2_failure`: part of the object lost or part of its surroundings taken in); YOLOv8 a
  low-resolution mask upsampled, fingers not cut out.  A dilated mask reads as the
  object closer to the camera, an eroded one farther (SilRef §IV-D2).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import gtsam
import numpy as np
from scipy import ndimage

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.frontends.camera import image_shape, pixel_rays
from manipgraph.objects import Box, ObjectModel
from manipgraph.records import Plane, SilhouetteMask
from manipgraph.robots.hands import HAND_FINGER_HALF_THICKNESS, HAND_PALM_HALF, HAND_PHALANX_LENGTHS
from manipgraph.robots.model import RobotModel
from manipgraph.robots.sensors import Mount
from manipgraph.sim.masks import corrupt_mask
from manipgraph.sim.raycast import Raycaster

PHALANX_WIDTH = 0.016  # m: phalanx width across the flexion plane (nominal, as thick as it is deep)
PALM_THICKNESS = 0.010  # m: the palm box below its contact face z = 0
FLEX_STEPS = 241  # flexion angles scanned per finger (0.005 rad apart over the 1.2 rad range)
_FOUR_CONNECTED = ndimage.generate_binary_structure(2, 1)


@dataclass(frozen=True)
class Contacts:
    """True contact points ``p_G`` (N, 3) in the hand frame and the name of the pad that reads each one."""

    p_G: np.ndarray
    pads: tuple[str, ...]
    q: np.ndarray  # the hand's joint vector at the grasp


def grasp(hand: RobotModel, pads: list[Mount], model: ObjectModel, G_T_O: gtsam.Pose3, *,
          contact_tol: float = 0.002) -> Contacts:
    """Close every finger of the four-finger hand on ``model`` at ``G_T_O``; one contact per touching pad.

    Each finger's single tendon joint is scanned from open to its limit; the finger
    stops at the first angle where one of its pads' centres reaches the surface.  A
    pad counts as touching when its centre lies within ``contact_tol`` of the surface
    there; its contact point is the surface point nearest to it.  The palm pad touches
    when the object's lowest point lies within ``contact_tol`` of the palm face and
    inside the pad.  Raises :class:`MeasurementError` when the object intersects the
    open hand or nothing touches.
    """
    finger_pads = [m for m in pads if m.link != hand.root_link]
    theta = np.linspace(0.0, float(hand.upper[0]), FLEX_STEPS)
    dist = {}
    for m, track in zip(finger_pads, pad_tracks(hand, tuple(finger_pads))):
        dist[m.name] = (track, model.sdf(se3.inverse_transform_points(G_T_O, track)))
    q = np.zeros(hand.n_joints)
    points, names = [], []
    for i, joint in enumerate(hand.joint_names):
        mine = [m for m in finger_pads if m.link.startswith(joint.split("_")[0] + "_")]
        d = np.stack([dist[m.name][1] for m in mine])  # (3, steps)
        if np.any(d[:, 0] < 0.0):
            raise MeasurementError(f"grasp: the object intersects finger {i} of the open hand; place it inside")
        touched = np.flatnonzero(d.min(axis=0) <= 0.0)
        k = int(touched[0]) if touched.size else FLEX_STEPS - 1
        q[i] = theta[k]
        for m, row in zip(mine, d):
            if row[k] <= contact_tol:
                p_G = dist[m.name][0][k][None]
                p_O = model.closest_surface_point(se3.inverse_transform_points(G_T_O, p_G))
                points.append(se3.transform_points(G_T_O, p_O)[0])
                names.append(m.name)
    palm = [m for m in pads if m.link == hand.root_link]
    if palm:
        hull_G = se3.transform_points(G_T_O, np.asarray(model.mesh.convex_hull.vertices, dtype=float))
        low = hull_G[np.argmin(hull_G[:, 2])]
        half = palm[0].sensor.width / 2.0
        if low[2] <= contact_tol and np.all(np.abs(low[:2]) <= half):
            points.append(low)
            names.append(palm[0].name)
    if not points:
        raise MeasurementError("grasp: no pad touches the object; it lies outside the closing hand")
    return Contacts(np.array(points), tuple(names), q)


@cache
def pad_tracks(hand: RobotModel, pads: tuple[Mount, ...]) -> list[np.ndarray]:
    """Each pad centre's path ``p_G`` (FLEX_STEPS, 3) as its finger flexes from open to its limit (computed once:
    the fingers move independently and every joint of the hand has the same range)."""
    theta = np.linspace(0.0, float(hand.upper[0]), FLEX_STEPS)
    T = hand.fk_links(np.tile(theta[:, None], (1, hand.n_joints)), sorted({m.link for m in pads}))
    return [(T[m.link] @ np.append(m.L_T_S.translation(), 1.0))[:, :3] for m in pads]


def parallel_grasp(raycaster: Raycaster, G_T_O: gtsam.Pose3, heights: tuple[float, ...]) -> Contacts:
    """Two parallel jaws closing along ±x of G on the object at ``G_T_O``: one contact per jaw per height.

    The contacts lie in the plane y = 0 of G, all of them: SilRef's coplanar case (eq. 3).
    """
    h = np.asarray(heights, dtype=float)
    origins = np.concatenate([np.column_stack([np.full(h.size, s * 0.2), np.zeros(h.size), h]) for s in (1.0, -1.0)])
    directions = np.repeat(np.array([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]]), h.size, axis=0)
    t, hit, _ = raycaster.cast(G_T_O, origins, directions)
    if not hit.all():
        raise MeasurementError(f"parallel_grasp: a jaw misses the object at heights {h[~hit[:h.size]].tolist()} m")
    names = tuple(f"jaw_{side}_{k}" for side in ("pos", "neg") for k in range(h.size))
    return Contacts(origins + t[:, None] * directions, names, np.zeros(0))


def hand_occluders(hand: RobotModel, q: np.ndarray) -> list[tuple[Box, gtsam.Pose3]]:
    """The palm and the 12 phalanges as boxes ``(box, G_T_box)`` in the hand frame at joint vector ``q``."""
    palm = Box([2.0 * HAND_PALM_HALF + 2.0 * HAND_FINGER_HALF_THICKNESS] * 2 + [PALM_THICKNESS], name="palm")
    out = [(palm, se3.pose(t=[0.0, 0.0, -PALM_THICKNESS / 2.0]))]
    links = [link for link in hand.links if link != hand.root_link]
    for link, T in hand.fk_links(q, links).items():
        length = HAND_PHALANX_LENGTHS[("proximal", "middle", "distal").index(link.split("_")[1])]
        box = Box([2.0 * HAND_FINGER_HALF_THICKNESS, PHALANX_WIDTH, length], name=link)
        out.append((box, gtsam.Pose3(T[0]).compose(se3.pose(t=[0.0, 0.0, length / 2.0]))))
    return out


@dataclass(frozen=True)
class View:
    """One simulated camera image of a transparent object.

    ``visible``: the silhouette as a perfect detector returns it (occluders cut out);
    ``unoccluded``: the object's whole silhouette (occluders ignored); ``occluded``: the
    pixels where an occluder hides the object; ``depth``: the transparent depth image (z, m).
    """

    visible: SilhouetteMask
    unoccluded: SilhouetteMask
    occluded: np.ndarray
    depth: np.ndarray


@dataclass(frozen=True)
class TransparentDepth:
    """How a depth camera sees a transparent object (free choices, calibrated in the scenario's docs).

    ``edge_px``: width of the band inside the silhouette's edge where hits occur;
    ``p_edge``: probability that a band pixel returns the object's surface;
    ``edge_bias``: mean extra range of those returns (m, away from the camera: refraction);
    ``sigma``: range noise of every return (m).
    """

    edge_px: int = 2
    p_edge: float = 0.3
    edge_bias: float = 0.01
    sigma: float = 0.002


def render_view(raycaster: Raycaster, C_T_O: gtsam.Pose3, K: np.ndarray, shape: tuple[int, int], *,
                occluders: list[tuple[Raycaster, gtsam.Pose3]], background_C: Plane, depth_model: TransparentDepth,
                rng: np.random.Generator, stamp: float = 0.0) -> View:
    """Silhouettes and transparent depth of the object at ``C_T_O`` behind ``occluders`` ``(raycaster, C_T_B)``
    in front of the plane ``background_C`` (camera frame); raises when no object pixel is visible."""
    H, W = image_shape(shape)
    d_C = pixel_rays(K, (H, W)).reshape(-1, 3)
    zeros = np.zeros_like(d_C)
    t_obj, hit, _ = raycaster.cast(C_T_O, zeros, d_C)
    t_occ = np.full(len(d_C), np.inf)
    for occ, C_T_B in occluders:
        t, h, _ = occ.cast(C_T_B, zeros, d_C)
        t_occ = np.where(h, np.minimum(t_occ, t), t_occ)
    along = d_C @ background_C.n_W
    t_bg = np.where(along < -1e-9, background_C.offset / np.where(along < -1e-9, along, -1.0), np.inf)
    visible = hit & (t_obj < t_occ)
    if not visible.any():
        raise MeasurementError("render_view: no pixel sees the object (outside the image or hidden by the hand)")
    behind = np.minimum(t_occ, t_bg)
    band = (visible & ~ndimage.binary_erosion(visible.reshape(H, W), _FOUR_CONNECTED,
                                              iterations=depth_model.edge_px, border_value=1).ravel())
    returns = band & (rng.random(len(d_C)) < depth_model.p_edge)
    t = np.where(returns, t_obj + rng.exponential(depth_model.edge_bias, len(d_C)), behind)
    t = t + rng.normal(0.0, depth_model.sigma, len(d_C))
    depth = np.where(np.isfinite(t), t * d_C[:, 2], 0.0).reshape(H, W)
    return View(SilhouetteMask(visible.reshape(H, W), K, stamp), SilhouetteMask(hit.reshape(H, W), K, stamp),
                (hit & ~visible).reshape(H, W), np.clip(depth, 0.0, None))


def sam2_like(mask: SilhouetteMask, rng: np.random.Generator, *, max_grow_px: int, jagged: float) -> SilhouetteMask:
    """SAM2-like mask: dilated or eroded by 1..``max_grow_px`` px (sign and size uniform), jagged boundary."""
    grow = int(rng.integers(1, max_grow_px + 1)) * int(rng.choice([-1, 1])) if max_grow_px > 0 else 0
    try:
        return corrupt_mask(mask, rng, grow_px=grow, jagged=jagged)
    except MeasurementError:  # a thin silhouette eroded away: the detector returns the dilated one instead
        return corrupt_mask(mask, rng, grow_px=abs(grow), jagged=jagged)


def sam2_failure(mask: SilhouetteMask, rng: np.random.Generator, *, max_fraction: float) -> SilhouetteMask:
    """A SAM2 propagation failure (the mask tracked from an earlier image goes wrong on this one), one of two
    kinds with equal probability, ``f`` uniform in [``max_fraction`` / 4, ``max_fraction``]:

    * *loss*: the mask loses the part of the object beyond a line across it (a random direction in the
      image; ``f`` of its pixels), as when the object's far side is not segmented;
    * *leak*: the mask takes in what lies beside it on one side (the hand, the table, the background) —
      the mask smeared along a random image direction by ``f`` of its extent there.
    """
    m = mask.mask
    v, u = np.nonzero(m)
    a = rng.uniform(-np.pi, np.pi)
    direction = np.array([np.cos(a), np.sin(a)])
    along = u * direction[0] + v * direction[1]
    f = rng.uniform(max_fraction / 4.0, max_fraction)
    out = m.copy()
    if rng.random() < 0.5:
        out[v, u] = along <= np.quantile(along, 1.0 - f)
    else:
        steps = int(np.ceil(f * (along.max() - along.min() + 1.0)))
        for s in range(1, steps + 1):
            out |= ndimage.shift(m, (s * direction[1], s * direction[0]), order=0, cval=False)
    if not out.any():  # a one-pixel silhouette lost: keep it
        out = m.copy()
    return SilhouetteMask(mask=out, K=mask.K, stamp=mask.stamp)


def yolo_like(view: View, rng: np.random.Generator, *, scale: int, p_fingers_ignored: float
              ) -> SilhouetteMask | None:
    """YOLOv8-like mask: predicted at 1/``scale`` resolution and upsampled (block majority), the fingers not cut
    out with probability ``p_fingers_ignored``; ``None`` (a miss) when no block is a majority of object: a
    silhouette that small at the detector's resolution is not detected."""
    base = view.unoccluded if rng.random() < p_fingers_ignored else view.visible
    try:
        return corrupt_mask(base, rng, mosaic=scale)
    except MeasurementError:
        return None
