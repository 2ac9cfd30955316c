"""One handover of the ``inhand`` scenario: the true in-hand pose and what the four sensors show.

The in-hand RGB+GelSight paper, §VII-A (series A: its two-cube object) and §VII-B
(series B: the five objects of its Table 1, by the proxies of :data:`SUBJECTS`): a person hands
the object to a Robotiq 2F-85 in a random pose; the palm cameras give binary masks (after its MiDaS + RAFT
segmentation), the fingertip GelSight pads give depth images.  Here:

* the in-hand pose is drawn uniformly on the grasp family of the object
  (:class:`manipgraph.sim.templates.GraspFamily`: bar turned by θ about the
  closing axis, slid and offset in the pad plane, pads pressed in) within
  :class:`~.config.HandoverConfig`, redrawn until the object clears the palm;
  θ covers the half turn that the object's symmetry leaves distinguishable
  (the two-cube object is identical after a half turn about the closing axis,
  so no sensor can tell θ from θ + π: the draw and the templates stay in
  [−90°, 90°), as a marked object handed over "this end first" would; the seam
  at ±90° — the bar along the approach axis — is a grasp that hits the palm);
  series B's objects have ends that differ, so θ covers a full turn;
* the masks are rendered at the observed resolution and corrupted with the
  thesis's three noise kinds (:func:`manipgraph.sim.masks.corrupt_mask`) plus,
  per camera with ``dropout_probability``, a lost disc of the silhouette (its
  Fig. 9 case 6) and, for glass and shiny metal, a second one (its Fig. 15);
  a camera whose mask ends empty reports ``None``;
* the depth images are rendered with Gaussian depth noise and a contact
  region dilated beyond the rigid simulation's (its Fig. 16).

The noise magnitudes are calibrated so that the paper's method (``template``)
lands at the paper's 32/45 on series A (``docs/scenarios/inhand.md``).

Grasp category (Table 1): I when both cameras see the object, II when one does — "sees" meaning at least
``camera.category_min_pixels`` object pixels left after the fingers (``camera.occlude``) hide their part.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import Literal

import gtsam
import numpy as np
from scipy import ndimage

from manipgraph import objects
from manipgraph.errors import MeasurementError
from manipgraph.records import SilhouetteMask, TactileDepthImage
from manipgraph.scenarios import harness
from manipgraph.scenarios.inhand.config import InHandConfig
from manipgraph.sim import templates
from manipgraph.sim.masks import corrupt_mask


@dataclass(frozen=True)
class Subject:
    """An object handed over: catalogue ``name``, its grasp family, the handover's |slide| range (m; ``None``: the
    config's ``handover.slide``), its bottom tip ``tip_O`` (m, object frame: where the paper's Table 1 measures
    Δx/Δy/Δz after placing it upright), ``optics`` (which mask drop-out probability applies) and a title."""

    name: str
    family: templates.GraspFamily
    slide: float | None
    tip_O: tuple[float, float, float]
    optics: Literal["opaque", "refractive", "reflective"]
    title: str


def _long(width: float) -> templates.GraspFamily:
    """The pads across an object whose long axis is O z: θ over a full turn (its ends differ), the seam at −90°
    (the long axis along the approach axis, its top end at the palm: a grasp that hits the palm)."""
    return templates.GraspFamily((0.0, 0.0, 1.0), (1.0, 0.0, 0.0), width, 2.0 * np.pi, -np.pi / 2)


#: The objects of the series (the paper's §VII-A 3-D printed object; §VII-B Table 1's five, by their proxies in
#: :mod:`manipgraph.objects.catalogue`); the two-cube object's bar (15 mm square, along O x) between the pads.
SUBJECTS = {s.name: s for s in (
    Subject("two_cubes_handle", templates.GraspFamily((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.015, np.pi, -np.pi / 2),
            None, (-0.08, 0.0, 0.0), "opaque", "two cubes with a handle"),
    Subject("test_tube", _long(0.016), 0.025, (0.0, 0.0, -0.053), "refractive", "translucent test tube"),
    Subject("crystal_tube", _long(0.015), 0.025, (0.0, 0.0, -0.0575), "refractive", "crystal test tube"),
    Subject("plastic_bolt", _long(0.010), 0.015, (0.0, 0.0, -0.025), "opaque", "plastic bolt"),
    Subject("bearing_shaft", _long(0.012), 0.025, (0.0, 0.0, -0.051), "reflective", "stainless bearing shaft"),
    Subject("metal_fixture", templates.GraspFamily((1.0, 0.0, 0.0), (0.0, 0.0, 1.0), 0.006, 2.0 * np.pi, -np.pi / 2),
            0.020, (-0.030, 0.0, 0.0), "reflective", "shiny metal fixture"),
)}
#: Series → its objects, in the paper's Table 1 order for B.
SERIES = {"A": ("two_cubes_handle",),
          "B": ("test_tube", "crystal_tube", "plastic_bolt", "bearing_shaft", "metal_fixture")}


def subject(config: InHandConfig, seed: int) -> Subject:
    """The object of a trial: ``config.object``, or the series' objects in turn by the trial's seed."""
    names = SERIES[config.series] if config.object == "series" else (config.object,)
    return SUBJECTS[names[int(seed) % len(names)]]


# Random streams of a trial (harness.Trial.rng): purpose[, sensor index].
_POSE, _MASK, _DEPTH = "pose", "mask", "depth"


@lru_cache(maxsize=2)
def rig(template_width: int, rows: int, cols: int) -> templates.InHandRig:
    return templates.robotiq_rig(camera_shape=(template_width * 9 // 16, template_width), tactile_shape=(rows, cols))


def config_rig(config: InHandConfig) -> templates.InHandRig:
    return rig(config.camera.template_width, config.gelsight.rows, config.gelsight.cols)


def slide_range(config: InHandConfig, sub: Subject) -> float:
    return config.handover.slide if sub.slide is None else sub.slide


def grid(config: InHandConfig, sub: Subject) -> templates.TemplateGrid:
    """The coarse grid: θ over the family's period, slide and offset over the handover ranges."""
    m, h, fam = config.matcher, config.handover, sub.family
    slide = slide_range(config, sub)
    pens = sorted(m.penetrations)
    pen_step = float(np.min(np.diff(pens))) if len(pens) > 1 else 1.0
    return templates.TemplateGrid(theta=(fam.theta_start, fam.theta_start + fam.theta_period - 1e-9, m.coarse_angle),
                                  slide=(-slide, slide + 1e-12, m.coarse_length),
                                  offset=(-h.offset, h.offset + 1e-12, m.coarse_length),
                                  penetration=(pens[0], pens[-1] + 1e-12, pen_step))


@dataclass(frozen=True)
class Handover:
    """One trial's truth and sensor data (observed resolution)."""

    subject: Subject
    params: np.ndarray  # (θ, slide, offset, penetration)
    G_T_O: gtsam.Pose3
    gap: float  # m, the opening the finger joint reads
    masks: dict[str, SilhouetteMask | None]
    depth: dict[str, TactileDepthImage]
    dropped: dict[str, bool]  # which masks lost a part
    visible_px: dict[str, int]  # object pixels per camera after the fingers, before noise
    hidden_px: dict[str, int]  # object pixels per camera that the fingers hide
    category: str  # Table 1's grasp category (:func:`grasp_category`)


def grasp_category(visible_px: dict[str, int], min_pixels: int) -> str:
    """Table 1's grasp category: I when every camera sees at least ``min_pixels`` object pixels, II otherwise."""
    return "I" if all(v >= min_pixels for v in visible_px.values()) else "II"


def draw_pose(config: InHandConfig, sub: Subject, rng: np.random.Generator, tries: int = 200) -> np.ndarray:
    name, fam = sub.name, sub.family
    model, r, h, slide = objects.get(name), config_rig(config), config.handover, slide_range(config, sub)
    for _ in range(tries):
        p = np.array([rng.uniform(fam.theta_start, fam.theta_start + fam.theta_period), rng.uniform(-slide, slide),
                      rng.uniform(-h.offset, h.offset), rng.uniform(h.penetration_min, h.penetration_max)])
        if templates.fits(model, r, fam.pose(p, r)):
            return p
    raise MeasurementError(f"no handover of {name} within the configured ranges clears the palm after {tries} draws")


def observe(trial: harness.Trial) -> Handover:
    """The trial's object (:func:`subject`) handed over in a random pose, seen by the four sensors."""
    sub = subject(trial.config, trial.seed)
    return handover(trial, sub, draw_pose(trial.config, sub, trial.rng(_POSE)))


def handover(trial: harness.Trial, sub: Subject, params: np.ndarray) -> Handover:
    """Object ``sub`` held at grasp ``params`` of its family: the sensor data with the configured noise."""
    config = trial.config
    r = config_rig(config)
    G_T_O, gap = sub.family.pose(params, r), sub.family.gap(params)
    rc = harness.raycaster(objects.get(sub.name))
    cams = [c.scaled(config.camera.observed_factor) for c in r.cameras]
    views = templates.render_views(rc, r, G_T_O, gap, cameras=())  # the pads' depth images
    masks, dropped, visible, hidden = {}, {}, {}, {}
    for k, cam in enumerate(cams):
        rng = trial.rng(_MASK, k)
        whole, shadow = templates.finger_shadow(rc, r, cam, G_T_O, gap)
        clean = whole & ~shadow if config.camera.occlude else whole
        visible[cam.name] = int(clean.sum())
        hidden[cam.name] = int(whole.sum()) - visible[cam.name]
        masks[cam.name], dropped[cam.name] = noisy_mask(clean, cam.K, config, rng, sub.optics)
    depth = {}
    for k, pad in enumerate(r.pads):
        rng = trial.rng(_DEPTH, k)
        depth[pad.name] = tactile_image(views[pad.name], pad, config, rng)
    return Handover(sub, params, G_T_O, gap, masks, depth, dropped, visible, hidden,
                    grasp_category(visible, config.camera.category_min_pixels))


def noisy_mask(clean: np.ndarray, K: np.ndarray, config: InHandConfig, rng: np.random.Generator,
               optics: str = "opaque") -> tuple[SilhouetteMask | None, bool]:
    """The segmented mask of one camera (``None`` when nothing is left) and whether a part was dropped.

    A disc is lost with ``mask_noise.dropout_probability`` for any object (the
    paper's Fig. 9 case 6), and a second one with the probability of the
    object's ``optics`` for glass and shiny metal (its Fig. 15: refraction and
    a dominating reflection taken for background).
    """
    n = config.mask_noise
    if not clean.any():
        return None, False
    m = clean.copy()
    extra = {"opaque": (), "refractive": (n.refraction_dropout_probability,),
             "reflective": (n.reflection_dropout_probability,)}[optics]
    dropped = False
    for p in (n.dropout_probability, *extra):
        if rng.random() >= p or not m.any():
            continue
        dropped = True
        v, u = np.nonzero(m)
        i = int(rng.integers(len(v)))
        radius = n.dropout_fraction * max(np.ptp(v), np.ptp(u), 1) / 2.0
        rows, cols = np.mgrid[0:m.shape[0], 0:m.shape[1]]
        m &= (rows - v[i]) ** 2 + (cols - u[i]) ** 2 > radius ** 2
    if not m.any():
        return None, dropped
    try:
        out = corrupt_mask(SilhouetteMask(mask=m, K=K), rng, grow_px=int(rng.integers(-n.grow_px, n.grow_px + 1)),
                           jagged=n.jagged)
    except MeasurementError:  # erosion removed a thin remainder entirely
        return None, dropped
    return out, dropped


def tactile_image(depth: np.ndarray, pad: templates.PadView, config: InHandConfig, rng: np.random.Generator
                  ) -> TactileDepthImage:
    g = config.gelsight
    d = depth.copy()
    contact = d > 0
    if g.contact_grow_px and contact.any():
        grown = ndimage.binary_dilation(contact, iterations=g.contact_grow_px) & ~contact
        d[grown] = d[contact].mean()
        contact = d > 0
    if g.depth_sigma > 0:
        d[contact] += rng.normal(0.0, g.depth_sigma, int(contact.sum()))
    return TactileDepthImage(depth=np.clip(d, 0.0, pad.max_depth), pixel_pitch=pad.pixel_pitch,
                             max_depth=pad.max_depth, sensor=pad.name)
