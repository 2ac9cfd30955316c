"""In-hand sensor rendering for the template matcher: the rig, the grasp grid, template banks, encoder training.

The in-hand RGB+GelSight paper (§IV, §VI) renders, for an object held by a Robotiq
2F-85, what its two palm cameras (binary masks) and two fingertip GelSight pads
(depth images normalised by the maximal depth) would show, over a grid of
in-hand poses — and, for training its autoencoders, over random grasps of
"dummy objects" stacked from primitives.  This module is that renderer:

* :class:`InHandRig` — camera views and pad views in the gripper frame G
  (``base_link``: fingers close along x, approach along z), the pads' pose as a
  function of the opening (tabulated from the gripper's forward kinematics:
  the 2F-85's parallel linkage keeps the pads parallel while their height
  changes with the opening); :func:`robotiq_rig` builds it from
  :func:`manipgraph.robots.hands.robotiq_inhand_sensors`.
* :class:`GraspFamily` — in-hand poses of a parallel grasp with an object
  axis in the pad plane: parameters ``(θ, slide, offset, penetration)`` — the
  axis turned by θ about the closing axis, the object slid by ``slide`` along
  it and by ``offset`` across it in the pad plane, both pads pressed
  ``penetration`` into it (opening = width − 2·penetration), centred between
  the pads (the fingers close symmetrically).
* :func:`render_views` — masks (:func:`manipgraph.sim.camera.render_silhouette`)
  and tactile depth (:func:`manipgraph.sim.tactile.render_tactile_depth`) of one pose;
* :func:`build_bank` — a :class:`~manipgraph.frontends.template.TemplateBank`
  over a :class:`TemplateGrid`, cached on disk by (object geometry, rig, family,
  grid) under ``$MANIPGRAPH_CACHE`` (default ``~/.cache/manipgraph``)/templates;
  :func:`bank_renderer` renders arbitrary parameter rows (the matcher's fine stage).
* :func:`train_encoders` — the thesis's offline phase: random primitive stacks
  (:func:`primitive_stack`), random grasps, the renders, binarisation noise for
  the denoising mask encoder (:func:`manipgraph.sim.masks.corrupt_mask`), and
  :func:`manipgraph.frontends.template.fit_autoencoder`.

Hand pixels are not foreground: the masks hold the object alone (the thesis's
fingers sit at fixed pixels and are known).  The fingers can hide the object:
:class:`FingerBox` — the inner finger pads (the URDF's boxes) and the inner
fingers (their visual meshes' bounding boxes in the link frame), posed by the
gripper's forward kinematics at the opening — removes from a camera's mask the
object pixels whose ray meets a finger first (:func:`finger_shadow`,
:func:`camera_mask` with ``occlude``: what the simulated world sees).  The template banks and the matcher's fine
stage render the object alone (no fingers; :meth:`InHandRig.digest`
leaves the fingers out because no bank depends on them).  The knuckles and the
outer fingers are left out: below the palm clearance or outboard of the inner
fingers, no ray from a palm camera to an object between the pads meets them
first.  The gel's elastic deformation is not modelled (as in the thesis).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass, field
from functools import cached_property
from pathlib import Path

import gtsam
import numpy as np
import trimesh

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.frontends.camera import pixel_rays
from manipgraph.frontends.template import ConvAutoencoder, TemplateBank, fit_autoencoder
from manipgraph.geometry import OrientedBox
from manipgraph.objects.model import ObjectModel
from manipgraph.objects.primitives import Box, Capsule, Cylinder, Sphere, Union
from manipgraph.sim.masks import corrupt_mask
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.tactile import render_tactile_depth

_BANK_VERSION = 1
FINGER_JOINT_MAX = 0.8  # rad: the 2F-85's finger_joint stroke (0 = open), see manipgraph.robots.assets
#: The 2F-85 links that can hide the object from a palm camera (see the module docstring).
OCCLUDER_LINKS = ("left_inner_finger_pad", "right_inner_finger_pad", "left_inner_finger", "right_inner_finger")


@dataclass(frozen=True)
class CameraView:
    """A camera fixed on the hand: pose ``G_T_C``, intrinsics ``K`` for images of ``shape`` (H, W)."""

    name: str
    G_T_C: gtsam.Pose3
    K: np.ndarray
    shape: tuple[int, int]

    def scaled(self, factor: int) -> CameraView:
        """The same camera at ``factor`` × the resolution (pixel centres kept consistent)."""
        K = np.diag([factor, factor, 1.0]) @ self.K
        K[:2, 2] = (self.K[:2, 2] + 0.5) * factor - 0.5
        return CameraView(self.name, self.G_T_C, K, (self.shape[0] * factor, self.shape[1] * factor))


@dataclass(frozen=True)
class PadView:
    """A GelSight pad on a finger: rotation ``R_G_S`` and origin ``origins_G[i]`` at opening ``gaps[i]`` (m)."""

    name: str
    R_G_S: np.ndarray
    gaps: np.ndarray
    origins_G: np.ndarray
    shape: tuple[int, int]
    pixel_pitch: float
    max_depth: float

    def G_T_S(self, gap: float) -> gtsam.Pose3:
        if not (self.gaps[0] <= gap <= self.gaps[-1]):
            raise MeasurementError(f"{self.name}: opening {gap * 1e3:.2f} mm outside the gripper's range "
                                   f"[{self.gaps[0] * 1e3:.1f}, {self.gaps[-1] * 1e3:.1f}] mm")
        origin = [np.interp(gap, self.gaps, self.origins_G[:, k]) for k in range(3)]
        return se3.pose(self.R_G_S, origin)

    @property
    def half_extent(self) -> tuple[float, float]:
        """Half the sensing area along the pad's x (columns) and y (rows), metres."""
        return self.shape[1] * self.pixel_pitch / 2.0, self.shape[0] * self.pixel_pitch / 2.0


@dataclass(frozen=True)
class FingerBox:
    """A part of a finger as a box: half extents ``half`` (m) along its axes, rotation ``R_G_B`` (the 2F-85's
    parallel linkage keeps the inner fingers' orientation over the stroke), centre ``centres_G[i]`` at opening
    ``gaps[i]``."""

    name: str
    R_G_B: np.ndarray
    gaps: np.ndarray
    centres_G: np.ndarray
    half: np.ndarray

    def centre(self, gap: float) -> np.ndarray:
        return np.array([np.interp(gap, self.gaps, self.centres_G[:, k]) for k in range(3)])

    def at(self, gap: float) -> OrientedBox:
        """The box in G at opening ``gap``."""
        return OrientedBox(self.R_G_B, self.centre(gap), self.half)


@dataclass(frozen=True)
class InHandRig:
    """Cameras, pads and the fingers' boxes (:class:`FingerBox`) in the gripper frame; ``palm_z`` is the lowest
    height (G z, m) an object may reach."""

    cameras: tuple[CameraView, ...]
    pads: tuple[PadView, ...]
    palm_z: float
    fingers: tuple[FingerBox, ...]

    def grasp_centre(self, gap: float) -> np.ndarray:
        """Midpoint of the pads' surfaces at opening ``gap``."""
        return np.mean([se3.translation(p.G_T_S(gap)) for p in self.pads], axis=0)

    @cached_property
    def digest(self) -> str:
        """Hash of the cameras, pads and palm (the fingers are left out: no template bank renders them)."""
        data = {"cameras": [(c.name, se3.logmap(c.G_T_C).round(9).tolist(), np.round(c.K, 9).tolist(), c.shape)
                            for c in self.cameras],
                "pads": [(p.name, np.round(p.R_G_S, 9).tolist(), np.round(p.gaps, 9).tolist(),
                          np.round(p.origins_G, 9).tolist(), p.shape, p.pixel_pitch, p.max_depth) for p in self.pads],
                "palm_z": self.palm_z}
        return hashlib.sha256(json.dumps(data, sort_keys=True).encode()).hexdigest()[:16]

    def sensors(self) -> dict[str, str]:
        """Sensor name → template kind (``mask`` / ``depth``)."""
        return {**{c.name: "mask" for c in self.cameras}, **{p.name: "depth" for p in self.pads}}


def robotiq_rig(camera_shape: tuple[int, int] = (36, 64), tactile_shape: tuple[int, int] = (48, 64),
                palm_z: float = 0.085, samples: int = 33) -> InHandRig:
    """The in-hand RGB+GelSight paper's hand: the Robotiq 2F-85 with its palm cameras and GelSight pads
    (:func:`~manipgraph.robots.hands.robotiq_inhand_sensors`).

    The palm cameras keep the ELP camera's field of view at ``camera_shape``
    pixels (intrinsics scaled from :data:`~manipgraph.robots.sensors.ELP_PALM_CAMERA`);
    the GelSight keeps its sensing area at ``tactile_shape`` pixels.  The pads'
    poses are tabulated at ``samples`` finger-joint values over the whole stroke.
    """
    from manipgraph.robots.assets import robotiq_2f_85
    from manipgraph.robots.hands import robotiq_inhand_sensors

    robot = robotiq_2f_85()
    mounts = robotiq_inhand_sensors(robot)
    cams = [m for m in mounts if m.name.startswith("palm_camera")]
    pads = [m for m in mounts if m.name.startswith("gelsight")]
    cameras = []
    for m in cams:
        s = m.sensor
        f = camera_shape[1] / s.width
        K = np.array([[s.fx * f, 0.0, (s.cx + 0.5) * f - 0.5], [0.0, s.fy * f, (s.cy + 0.5) * f - 0.5],
                      [0.0, 0.0, 1.0]])
        cameras.append(CameraView(m.name, m.B_T_S(np.zeros(robot.n_joints)), K, tuple(camera_shape)))
    qs = np.linspace(0.0, FINGER_JOINT_MAX, samples)
    poses = {m.name: [B_T_L.compose(m.L_T_S) for B_T_L in robot.fk_batch(qs[:, None], m.link)] for m in pads}
    origins = {n: np.array([se3.translation(T) for T in ts]) for n, ts in poses.items()}
    gaps = np.linalg.norm(origins[pads[0].name] - origins[pads[1].name], axis=1)
    order = np.argsort(gaps)
    fk = robot.fk_links(qs[:, None], list(OCCLUDER_LINKS))
    fingers = []
    for v in robot.description.visuals:
        if v.link not in OCCLUDER_LINKS:
            continue
        if v.kind == "box":
            lo, hi = -np.asarray(v.size) / 2.0, np.asarray(v.size) / 2.0
        else:  # the mesh's bounding box in the visual's frame
            lo, hi = trimesh.load(v.mesh_path, force="mesh").bounds * v.scale
        L_T_B = v.L_T_V.compose(se3.pose(np.eye(3), (lo + hi) / 2.0))
        T = fk[v.link] @ L_T_B.matrix()
        fingers.append(FingerBox(v.link, T[0, :3, :3], gaps[order], T[order, :3, 3], (hi - lo) / 2.0))
    views = []
    for m in pads:
        pad = m.sensor
        pitch = pad.width / tactile_shape[1]
        views.append(PadView(m.name, se3.rotation(poses[m.name][0]), gaps[order], origins[m.name][order],
                             tuple(tactile_shape), pitch, pad.max_depth))
    return InHandRig(tuple(cameras), tuple(views), palm_z, tuple(fingers))


@dataclass(frozen=True)
class GraspFamily:
    """Parallel grasps of ``axis_O`` (in the pad plane) with ``normal_O`` along the closing axis; the object is
    ``width`` (m) across the pads there.  θ has period ``theta_period`` (rad): π for an object that a half turn
    about the closing axis maps onto itself (the symmetry's fundamental domain), 2π otherwise; it is kept in
    ``[theta_start, theta_start + theta_period)`` — put the seam where no grasp fits the hand, so that no two
    templates on either side of it look alike."""

    axis_O: tuple[float, float, float]
    normal_O: tuple[float, float, float]
    width: float
    theta_period: float = 2.0 * np.pi
    theta_start: float = 0.0

    def wrap(self, theta: float) -> float:
        """θ in ``[theta_start, theta_start + theta_period)``."""
        return self.theta_start + float(np.mod(theta - self.theta_start, self.theta_period))

    def gap(self, params: np.ndarray) -> float:
        return self.width - 2.0 * float(params[3])

    def pose(self, params: np.ndarray, rig: InHandRig) -> gtsam.Pose3:
        """``G_T_O`` of one parameter row ``(θ, slide, offset, penetration)``."""
        theta, slide, offset, _ = (float(v) for v in params)
        a_G = np.array([0.0, np.cos(theta), np.sin(theta)])
        b_G = np.array([0.0, -np.sin(theta), np.cos(theta)])
        n_G = np.array([1.0, 0.0, 0.0])
        a_O, n_O = np.asarray(self.axis_O, float), np.asarray(self.normal_O, float)
        R_G_O = np.column_stack([n_G, a_G, b_G]) @ np.column_stack([n_O, a_O, np.cross(n_O, a_O)]).T
        centre = rig.grasp_centre(self.gap(params))
        return se3.pose(R_G_O, centre + slide * a_G + offset * b_G)


@dataclass(frozen=True)
class TemplateGrid:
    """Grid values per parameter: ``(start, stop, step)`` with ``stop`` included when on the grid."""

    theta: tuple[float, float, float]
    slide: tuple[float, float, float]
    offset: tuple[float, float, float]
    penetration: tuple[float, float, float]

    def params(self) -> np.ndarray:
        axes = []
        for name, (a, b, s) in asdict(self).items():
            if s <= 0 or b < a:
                raise ConfigError(f"template grid {name}: need step > 0 and stop ≥ start, got {(a, b, s)}")
            axes.append(a + s * np.arange(int(np.floor((b - a) / s + 1e-9)) + 1))
        return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 4)


def fits(model: ObjectModel, rig: InHandRig, G_T_O: gtsam.Pose3) -> bool:
    """Whether the object clears the palm (every mesh vertex above ``rig.palm_z``)."""
    return bool(se3.transform_points(G_T_O, np.asarray(model.mesh.vertices))[:, 2].min() >= rig.palm_z)


def camera_mask(raycaster: Raycaster, rig: InHandRig, cam: CameraView, G_T_O: gtsam.Pose3, gap: float, *,
                occlude: bool = False) -> np.ndarray:
    """The object's mask in camera ``cam`` (a pixel is set when its centre ray hits the object), with
    ``occlude`` less the pixels whose ray enters one of ``rig.fingers`` (at opening ``gap``) before the object."""
    if occlude:
        whole, hidden = finger_shadow(raycaster, rig, cam, G_T_O, gap)
        return whole & ~hidden
    return _object_hits(raycaster, cam, G_T_O)[1]


def finger_shadow(raycaster: Raycaster, rig: InHandRig, cam: CameraView, G_T_O: gtsam.Pose3, gap: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """The object's mask in camera ``cam`` without the fingers and the part of it they hide (one ray cast)."""
    (d_C, t), hit = _object_hits(raycaster, cam, G_T_O)
    hidden = np.zeros(hit.size, dtype=bool)
    if hit.any():
        d_G = se3.rotate_vectors(cam.G_T_C, d_C)
        o_G = se3.translation(cam.G_T_C)
        for box in rig.fingers:
            hidden |= box.at(gap).entry(o_G, d_G) < t
    return hit, hit & hidden.reshape(cam.shape)


def _object_hits(raycaster: Raycaster, cam: CameraView, G_T_O: gtsam.Pose3):
    """``((d_C, t), mask)``: the pixel rays (N, 3), their hit distances and the object's mask (H, W)."""
    d_C = pixel_rays(cam.K, cam.shape).reshape(-1, 3)
    t, hit, _ = raycaster.cast(cam.G_T_C.between(G_T_O), np.zeros_like(d_C), d_C)
    return (d_C, t), hit.reshape(cam.shape)


def render_views(raycaster: Raycaster, rig: InHandRig, G_T_O: gtsam.Pose3, gap: float, *,
                 cameras: Sequence[CameraView] | None = None) -> dict[str, np.ndarray]:
    """Sensor name → image: each camera's mask (bool, all False when the object is out of view; the fingers do
    not occlude, as in the template banks — :func:`finger_shadow` gives what they hide) and each pad's depth
    image (metres of indentation)."""
    out: dict[str, np.ndarray] = {cam.name: camera_mask(raycaster, rig, cam, G_T_O, gap)
                                  for cam in (rig.cameras if cameras is None else cameras)}
    for pad in rig.pads:
        out[pad.name] = render_tactile_depth(raycaster, pad.G_T_S(gap).between(G_T_O), pad.shape, pad.pixel_pitch,
                                             pad.max_depth, sensor=pad.name).depth
    return out


def _normalised(rig: InHandRig, views: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    depth = {p.name: p.max_depth for p in rig.pads}
    return {k: (v / depth[k] if k in depth else v).astype(np.float32) for k, v in views.items()}


def render_bank(model: ObjectModel, rig: InHandRig, family: GraspFamily, params: np.ndarray, *,
                progress: Callable[[int, int], None] | None = None, raycaster: Raycaster | None = None
                ) -> TemplateBank | None:
    """Templates at the parameter rows that fit the hand (θ wrapped into its period; rows that hit the palm, pass
    through a finger or exceed the gripper's stroke are left out); ``None`` when no row fits."""
    rc = raycaster or Raycaster(model)
    rows, poses, images = [], [], {name: [] for name in rig.sensors()}
    for i, p in enumerate(np.asarray(params, dtype=float)):
        p = p.copy()
        p[0] = family.wrap(p[0])
        gap = family.gap(p)
        if p[3] < 0 or not (rig.pads[0].gaps[0] <= gap <= rig.pads[0].gaps[-1]):
            continue
        G_T_O = family.pose(p, rig)
        if not fits(model, rig, G_T_O):
            continue
        try:
            views = render_views(rc, rig, G_T_O, gap)
        except MeasurementError:  # the object would pass through a finger behind its pad
            continue
        for name, img in _normalised(rig, views).items():
            images[name].append(img)
        rows.append(p)
        poses.append(G_T_O.matrix())
        if progress is not None:
            progress(i + 1, len(params))
    if not rows:
        return None
    return TemplateBank(np.array(rows), np.array(poses), {n: np.array(v, dtype=np.float32) for n, v in images.items()},
                        rig.sensors(), np.array([family.theta_period, 0.0, 0.0, 0.0]))


def bank_renderer(model: ObjectModel, rig: InHandRig, family: GraspFamily
                  ) -> Callable[[np.ndarray], TemplateBank | None]:
    """``params → TemplateBank`` for the matcher's fine stage (one shared ray caster)."""
    rc = Raycaster(model)
    return lambda params: render_bank(model, rig, family, params, raycaster=rc)


def cache_dir() -> Path:
    return Path(os.environ.get("MANIPGRAPH_CACHE", Path.home() / ".cache" / "manipgraph")) / "templates"


def bank_key(model: ObjectModel, rig: InHandRig, family: GraspFamily, grid: TemplateGrid) -> str:
    """Hash of what a bank depends on: the object's geometry, the rig, the grasp family and the grid."""
    h = hashlib.sha256()
    h.update(model.name.encode())
    h.update(np.round(np.asarray(model.mesh.vertices), 9).tobytes())
    h.update(json.dumps({"rig": rig.digest, "family": asdict(family), "grid": asdict(grid), "v": _BANK_VERSION},
                        sort_keys=True).encode())
    return h.hexdigest()[:20]


def build_bank(model: ObjectModel, rig: InHandRig, family: GraspFamily, grid: TemplateGrid, *,
               directory: str | Path | None = None, progress: Callable[[int, int], None] | None = None
               ) -> TemplateBank:
    """The template bank over ``grid``, read from the disk cache when it was rendered before."""
    folder = Path(directory) if directory is not None else cache_dir()
    path = folder / f"{model.name}-{bank_key(model, rig, family, grid)}.npz"
    kinds = rig.sensors()
    if path.is_file():
        with np.load(path) as data:
            images = {n: data[f"img_{n}"].astype(np.float32) for n in kinds}
            return TemplateBank(data["params"], data["G_T_O"], images, kinds, data["periods"])
    bank = render_bank(model, rig, family, grid.params(), progress=progress)
    if bank is None:
        raise ConfigError(f"template grid {grid}: no pose of {model.name} fits the hand")
    folder.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(".tmp.npz")
    np.savez_compressed(tmp, params=bank.params, G_T_O=bank.G_T_O, periods=bank.periods,
                        **{f"img_{n}": (v.astype(np.uint8) if kinds[n] == "mask" else v.astype(np.float16))
                           for n, v in bank.images.items()})
    tmp.replace(path)
    return bank


# ------------------------------------------------------------------------------------------ encoder training
def primitive_stack(rng: np.random.Generator) -> ObjectModel:
    """A "dummy object" of the in-hand RGB+GelSight paper (§IV, Fig. 4a): 2–3 random primitives (box, cylinder,
    capsule, sphere; the library has no pyramid or cone primitive) of 8–50 mm, stacked along z with random
    lateral offsets and turns."""
    parts, z = [], 0.0
    for _ in range(int(rng.integers(2, 4))):
        kind = int(rng.integers(4))
        if kind == 0:
            size = rng.uniform(0.008, 0.05, 3)
            part, h = Box(size), size[2]
        elif kind == 1:
            r, h = rng.uniform(0.005, 0.02), rng.uniform(0.01, 0.05)
            part = Cylinder(r, h)
        elif kind == 2:
            r, length = rng.uniform(0.005, 0.015), rng.uniform(0.01, 0.04)
            part, h = Capsule(r, length), length + 2 * r
        else:
            r = rng.uniform(0.006, 0.02)
            part, h = Sphere(r), 2 * r
        turn = gtsam.Rot3.Rz(rng.uniform(0, np.pi))
        xy = rng.uniform(-0.006, 0.006, 2)
        parts.append((part, gtsam.Pose3(turn, np.array([xy[0], xy[1], z + h / 2]))))
        z += 0.85 * h
    shift = gtsam.Pose3(gtsam.Rot3(), np.array([0.0, 0.0, -z / 2]))
    return Union([(p, shift.compose(T)) for p, T in parts], name="primitive_stack")


def random_grasp(model: ObjectModel, rig: InHandRig, rng: np.random.Generator,
                 penetration: tuple[float, float] = (2e-4, 1e-3), tries: int = 20) -> tuple[gtsam.Pose3, float] | None:
    """A random parallel grasp of ``model``: random orientation and lateral placement, centred between the pads
    at the width its surface has inside the pad footprint; ``None`` when none of ``tries`` fits the hand."""
    p_O, _ = model.surface_samples(4000, seed=int(rng.integers(1 << 30)))
    hx, hy = rig.pads[0].half_extent
    for _ in range(tries):
        R = gtsam.Rot3.Expmap(rng.normal(size=3) * 3.0)
        t_A = np.array([0.0, *rng.uniform(-0.01, 0.01, 2)])  # the object's origin in the grasp-centre frame A
        p_A = p_O @ R.matrix().T + t_A
        foot = (np.abs(p_A[:, 1]) <= hx) & (np.abs(p_A[:, 2]) <= hy)
        if foot.sum() < 10:
            continue
        lo, hi = p_A[foot, 0].min(), p_A[foot, 0].max()
        gap = (hi - lo) - 2.0 * rng.uniform(*penetration)
        if not (rig.pads[0].gaps[0] <= gap <= rig.pads[0].gaps[-1]):
            continue
        t_A[0] -= (lo + hi) / 2.0  # centred between the pads
        G_T_O = gtsam.Pose3(R, rig.grasp_centre(gap) + t_A)
        if fits(model, rig, G_T_O):
            return G_T_O, gap
    return None


@dataclass
class TrainingSet:
    """Rendered training images: clean and noisy masks (N, H, W) and normalised tactile depth (M, h, w)."""

    clean: np.ndarray
    noisy: np.ndarray
    depth: np.ndarray
    objects: int = 0
    meta: dict = field(default_factory=dict)


def training_set(rig: InHandRig, n_objects: int, grasps_per_object: int, seed: int, *,
                 progress: Callable[[int, int], None] | None = None) -> TrainingSet:
    """Masks and depth images of random grasps of random primitive stacks (never a test object).

    Mask noise per image (the three kinds of the thesis's §IV): erosion or
    dilation by 0–2 pixels, boundary flips with probability 0–0.4, and a
    2 × 2 mosaic half of the time.
    """
    rng = np.random.default_rng(seed)
    clean, noisy, depth = [], [], []
    for i in range(n_objects):
        model = primitive_stack(rng)
        rc = Raycaster(model)
        for _ in range(grasps_per_object):
            grasp = random_grasp(model, rig, rng)
            if grasp is None:
                continue
            try:
                views = _normalised(rig, render_views(rc, rig, *grasp))
            except MeasurementError:  # the stack would pass through a finger behind its pad
                continue
            for cam in rig.cameras:
                m = views[cam.name] > 0.5
                clean.append(m)
                noisy.append(noisy_mask(m, cam.K, rng) if m.any() else m)
            depth.extend(views[p.name] for p in rig.pads)
        if progress is not None:
            progress(i + 1, n_objects)
    return TrainingSet(np.array(clean, dtype=np.float32), np.array(noisy, dtype=np.float32),
                       np.array(depth, dtype=np.float32), n_objects)


def noisy_mask(mask: np.ndarray, K: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """A binarisation-noise draw of the training distribution (see :func:`training_set`)."""
    from manipgraph.records import SilhouetteMask

    try:
        return corrupt_mask(SilhouetteMask(mask=mask, K=K), rng, grow_px=int(rng.integers(-2, 3)),
                            jagged=float(rng.uniform(0.0, 0.4)), mosaic=int(rng.choice([1, 2]))).mask
    except MeasurementError:  # erosion removed a thin silhouette entirely
        return np.zeros_like(mask)


def train_encoders(rig: InHandRig, *, n_objects: int = 60, grasps_per_object: int = 10, epochs: int = 8,
                   seed: int = 0, progress: Callable[[str, int, int, float], None] | None = None
                   ) -> tuple[dict[str, ConvAutoencoder], dict]:
    """The thesis's offline phase: render a :func:`training_set`, fit the denoising mask encoder (noisy → clean)
    and the tactile encoder (depth → depth).  Returns ``({"mask": …, "depth": …}, meta)``."""
    def rendered(i: int, total: int) -> None:
        if progress:
            progress("render", i, total, float("nan"))

    data = training_set(rig, n_objects, grasps_per_object, seed, progress=rendered)
    if len(data.clean) == 0:
        raise ConfigError("train_encoders: no grasp of the random objects fitted the hand; raise n_objects")
    losses: dict[str, float] = {}

    def track(name: str):
        def call(epoch: int, loss: float) -> None:
            losses[name] = loss
            if progress:
                progress(f"{name} encoder", epoch + 1, epochs, loss)
        return call

    enc = {"mask": fit_autoencoder(data.noisy, data.clean, seed=seed, epochs=epochs, progress=track("mask")),
           "depth": fit_autoencoder(data.depth, data.depth, seed=seed + 1, epochs=epochs, progress=track("depth"))}
    meta = {"seed": seed, "n_objects": n_objects, "grasps_per_object": grasps_per_object, "epochs": epochs,
            "mask_images": len(data.clean), "depth_images": len(data.depth), "final_loss": losses,
            "rig": rig.digest}
    return enc, meta
