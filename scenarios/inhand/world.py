"""One handover of the ``inhand`` scenario: the true in-hand pose and what the four sensors show.

The in-hand RGB+GelSight paper, §VII-A: a person hands the object to a Robotiq 2F-85
in a random pose; the palm cameras give binary masks (after its MiDaS + RAFT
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
* the masks are rendered at the observed resolution and corrupted with the
  thesis's three noise kinds (:func:`manipgraph.sim.masks.corrupt_mask`) plus,
  per camera with ``dropout_probability``, a lost disc of the silhouette (its
  Fig. 9 case 6); a camera whose mask ends empty reports ``None``;
* the depth images are rendered with Gaussian depth noise and, optionally, a
  contact region dilated beyond the rigid simulation's (its Fig. 16).

Grasp category (Table 1): I when both cameras see the object, II when one does.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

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

#: Series → (object, its grasp family): the bar of the two-cube object (15 mm square, along O x) between the pads.
FAMILIES = {"A": ("two_cubes_handle", templates.GraspFamily((1.0, 0.0, 0.0), (0.0, 1.0, 0.0), 0.015, np.pi,
                                                            -np.pi / 2))}

# Random streams of a trial (harness.Trial.rng): purpose[, sensor index].
_POSE, _MASK, _DEPTH = "pose", "mask", "depth"


@lru_cache(maxsize=2)
def rig(template_width: int, rows: int, cols: int) -> templates.InHandRig:
    return templates.robotiq_rig(camera_shape=(template_width * 9 // 16, template_width), tactile_shape=(rows, cols))


def config_rig(config: InHandConfig) -> templates.InHandRig:
    return rig(config.camera.template_width, config.gelsight.rows, config.gelsight.cols)


def grid(config: InHandConfig) -> templates.TemplateGrid:
    """The coarse grid: θ over the family's period, slide and offset over the handover ranges."""
    m, h, fam = config.matcher, config.handover, FAMILIES[config.series][1]
    pens = sorted(m.penetrations)
    pen_step = float(np.min(np.diff(pens))) if len(pens) > 1 else 1.0
    return templates.TemplateGrid(theta=(fam.theta_start, fam.theta_start + fam.theta_period - 1e-9, m.coarse_angle),
                                  slide=(-h.slide, h.slide + 1e-12, m.coarse_length),
                                  offset=(-h.offset, h.offset + 1e-12, m.coarse_length),
                                  penetration=(pens[0], pens[-1] + 1e-12, pen_step))


@dataclass(frozen=True)
class Handover:
    """One trial's truth and sensor data (observed resolution)."""

    params: np.ndarray  # (θ, slide, offset, penetration)
    G_T_O: gtsam.Pose3
    gap: float  # m, the opening the finger joint reads
    masks: dict[str, SilhouetteMask | None]
    depth: dict[str, TactileDepthImage]
    seen: dict[str, bool]  # which cameras see the object at all (before noise)
    dropped: dict[str, bool]  # which masks lost a part

    @property
    def category(self) -> str:
        return "I" if all(self.seen.values()) else "II"


def draw_pose(config: InHandConfig, rng: np.random.Generator, tries: int = 200) -> np.ndarray:
    name, fam = FAMILIES[config.series]
    model, r, h = objects.get(name), config_rig(config), config.handover
    for _ in range(tries):
        p = np.array([rng.uniform(fam.theta_start, fam.theta_start + fam.theta_period), rng.uniform(-h.slide, h.slide),
                      rng.uniform(-h.offset, h.offset), rng.uniform(h.penetration_min, h.penetration_max)])
        if templates.fits(model, r, fam.pose(p, r)):
            return p
    raise MeasurementError(f"no handover of {name} within the configured ranges clears the palm after {tries} draws")


def observe(trial: harness.Trial) -> Handover:
    """The series' object handed over in a random pose, seen by the four sensors."""
    config = trial.config
    name, fam = FAMILIES[config.series]
    return handover(trial, name, fam, draw_pose(config, trial.rng(_POSE)))


def handover(trial: harness.Trial, name: str, fam: templates.GraspFamily, params: np.ndarray) -> Handover:
    """Object ``name`` held at grasp ``params`` of ``fam``: the sensor data with the configured noise."""
    config = trial.config
    r = config_rig(config)
    G_T_O, gap = fam.pose(params, r), fam.gap(params)
    views = templates.render_views(harness.raycaster(objects.get(name)), r, G_T_O, gap,
                                   cameras=[c.scaled(config.camera.observed_factor) for c in r.cameras])
    masks, seen, dropped = {}, {}, {}
    for k, cam in enumerate(r.cameras):
        rng = trial.rng(_MASK, k)
        K = cam.scaled(config.camera.observed_factor).K
        seen[cam.name] = bool(views[cam.name].any())
        masks[cam.name], dropped[cam.name] = noisy_mask(views[cam.name], K, config, rng)
    depth = {}
    for k, pad in enumerate(r.pads):
        rng = trial.rng(_DEPTH, k)
        depth[pad.name] = tactile_image(views[pad.name], pad, config, rng)
    return Handover(params, G_T_O, gap, masks, depth, seen, dropped)


def noisy_mask(clean: np.ndarray, K: np.ndarray, config: InHandConfig, rng: np.random.Generator
               ) -> tuple[SilhouetteMask | None, bool]:
    """The segmented mask of one camera (``None`` when nothing is left) and whether a part was dropped."""
    n = config.mask_noise
    if not clean.any():
        return None, False
    m = clean.copy()
    dropped = bool(rng.random() < n.dropout_probability)
    if dropped:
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
