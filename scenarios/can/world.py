"""One trial's world: the true can, the thesis's 16 random parameters, and what the robot measures.

Tiago GelSight thesis, §4.3.1.  Every pose is built with the thesis's
``T(X, Θ)`` (eq. 4.1: ``R = Rx(l) Ry(m) Rz(n)``, translation X):

* true can ``W_T_O`` (black can of Fig. 4.3): position uniform in a workspace
  box, Θ ~ U(0, 2π)³;
* image estimate ``W_T_I = W_T_O · T(X_image, Θ_image)`` (eq. 4.4, blue can);
* sensor support ``W_T_SS = W_T_O · T(X_support, Θ_support)`` (eq. 4.5, yellow
  can): the can as proprioception places it;
* GelSight pad on the support can by α, δ, h, d (eq. 4.6).  The thesis writes
  ``T((d, 0, h), (δ, 0, α))``; it is read geometrically, as its text describes
  the parameters: δ turns the contact normal about the can axis, h is the pad
  centre's height on the can, α turns the pad about the contact normal, and d
  sets the contact: the gel surface sits ``2r − d`` from the axis, i.e. it is
  pressed ``d − r`` ∈ [0, 2] mm into the can (d = r: a line contact).
  Pad frame S as in :mod:`manipgraph.frontends.tactile`: +z into the can,
  α = 0 puts the pad's x axis (its long side) along the can axis.

The proprioceptive sensor pose is ``W_T_S = W_T_SS · SS_T_S`` and the
GelSight output is the support can's surface seen from it ("the Gelsight point
cloud will be on the yellow can surface"): a grid of rays from behind the pad
against the can mesh, hits refined on the SDF
(:func:`manipgraph.sim.tactile.render_tactile_depth`, the thesis's Open3D
ray casting), with Gaussian depth noise; pixels at or beyond the pad's maximal
depth are saturated and dropped.  Physically this is the pad on the true can at
``W_T_O · SS_T_S`` with its proprioception off by the support error.

The 16 parameters are the 12 error components and α, δ, h, d; the true pose
is drawn in addition (every error is expressed in the can frame, so it does
not change the statistics).  A second pad (``graph_two_gelsight``) sits on the
opposite finger of the parallel gripper: same h, facing the first across the
can, with its own support error (or the first one's, ``second_sensor_error``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph.errors import ConfigError, MeasurementError
from manipgraph.records import TactileDepthImage, TactilePatch
from manipgraph.robots.sensors import GELSIGHT
from manipgraph.scenarios import harness
from manipgraph.scenarios.can.config import CanConfig
from manipgraph.scenarios.config import ObjectSpec

_MAX_INDENTATION = 0.005  # m: deepest pad indentation d − r the placement may ask of a user's can
PAD = GELSIGHT
# Head camera of the robot (base frame).  The image error is drawn directly (eq. 4.4), so the camera
# pose only names the frame the detection is expressed in; the thesis neglects its own error.
W_T_C = se3.look_at((0.0, 0.0, 1.4), (0.6, 0.0, 0.8), up=(0.0, 0.0, 1.0))

# Purposes of the random streams of a trial (purpose[, pad, variant]).
_SETUP, _SECOND_SUPPORT, _DEPTH_NOISE = 0, 1, 2


@lru_cache(maxsize=4)
def can_model(spec: ObjectSpec):
    """The can of ``config.object``, refused unless it is a cylinder about z the pads can reach (eq. 4.6)."""
    model = spec.load()
    axis = model.symmetry.axis
    lo, hi = model.bounds
    if axis is None or abs(abs(float(axis[2])) - 1.0) > 1e-9 or not np.allclose(-lo[:2], hi[:2], atol=1e-4) \
            or abs(hi[0] - hi[1]) > 1e-4:
        raise ConfigError(f"config key 'object': the can experiment places pads on a cylinder about z centred "
                          f"in O (eq. 4.6); {model!r} is not declared so (give symmetry=cylinder_z for a mesh)")
    return model


def can_radius(model) -> float:
    """Radius of the can (a primitive's own, a mesh's half x extent)."""
    return float(getattr(model, "radius", 0.5 * model.extent[0]))


def check_reach(config: CanConfig) -> None:
    """Refuse a can whose radius the placement's absolute pad depths d (eq. 4.6) miss or crush."""
    r = can_radius(can_model(config.object))
    p = config.placement
    if not (0.0 <= p.depth_min - r and p.depth_max - r <= _MAX_INDENTATION):
        raise ConfigError(f"config key 'object': can radius {r * 1e3:.1f} mm; placement.depth_min … depth_max "
                          f"({p.depth_min * 1e3:g} … {p.depth_max * 1e3:g} mm) must lie 0–{_MAX_INDENTATION * 1e3:g} "
                          "mm beyond it (d − r is the pad's indentation)")



def thesis_transform(X: np.ndarray, Theta: np.ndarray) -> gtsam.Pose3:
    """Eq. 4.1: ``T(X, Θ)`` with ``R = Rx(l) · Ry(m) · Rz(n)`` and translation X (metres, radians)."""
    l_, m, n = (float(a) for a in Theta)  # the thesis's l, m, n
    R = gtsam.Rot3.Rx(l_).compose(gtsam.Rot3.Ry(m)).compose(gtsam.Rot3.Rz(n))
    return gtsam.Pose3(R, np.asarray(X, dtype=float))


def pad_on_can(radius: float, alpha: float, delta: float, h: float, d: float) -> gtsam.Pose3:
    """``O_T_S`` of a pad on a can of ``radius`` (eq. 4.6, read as in the module docstring)."""
    n = np.array([np.cos(delta), np.sin(delta), 0.0])  # outward contact normal
    axis = np.array([0.0, 0.0, 1.0])
    tangent = np.cross(axis, n)
    z = -n
    x = np.cos(alpha) * axis + np.sin(alpha) * tangent
    return se3.pose(np.column_stack([x, np.cross(z, x), z]), (2.0 * radius - d) * n + h * axis)


def opposite_pad(O_T_S: gtsam.Pose3, radius: float, d: float) -> gtsam.Pose3:
    """The pad facing ``O_T_S`` across the can on a parallel gripper's other finger (same indentation):
    ``2(2r − d)`` along +z, turned by π about the pad's y axis."""
    return O_T_S.compose(gtsam.Pose3(gtsam.Rot3.Ry(np.pi), np.array([0.0, 0.0, 2.0 * (2.0 * radius - d)])))


@dataclass(frozen=True)
class Setup:
    """One trial's random draw: the true can pose and the thesis's 16 parameters (SI units)."""

    W_T_O: gtsam.Pose3
    image_error: np.ndarray  # (6,) X (m), Θ (rad) of eq. 4.4
    support_error: np.ndarray  # (6,) of eq. 4.5
    second_support_error: np.ndarray  # (6,) the opposite pad's (graph_two_gelsight)
    alpha: float
    delta: float
    h: float
    d: float

    def params(self) -> dict:
        """The 16 parameters as plain JSON numbers."""
        return {"image_error": [float(v) for v in self.image_error],
                "support_error": [float(v) for v in self.support_error],
                "alpha": self.alpha, "delta": self.delta, "h_m": self.h, "d_m": self.d}


def _uniform_error(rng: np.random.Generator, translation: float, rotation: float) -> np.ndarray:
    return np.concatenate([rng.uniform(-translation, translation, 3), rng.uniform(-rotation, rotation, 3)])


def draw(config: CanConfig, trial: harness.Trial) -> Setup:
    """The trial's parameters, from the trial's stream ``_SETUP`` so that every method sees the same draw."""
    rng = trial.rng(_SETUP)
    c, a = np.asarray(config.workspace_center), config.workspace_half_extent
    W_T_O = thesis_transform(c + rng.uniform(-a, a, 3), rng.uniform(0.0, 2.0 * np.pi, 3))
    image_error = _uniform_error(rng, config.image.translation, config.image.rotation)
    support_error = _uniform_error(rng, config.support.translation, config.support.rotation)
    p = config.placement
    alpha, delta = rng.uniform(-np.pi, np.pi, 2)
    h = rng.uniform(-p.height, p.height)
    d = rng.uniform(p.depth_min, p.depth_max)
    if p.second_sensor_error == "shared":
        second = support_error
    else:
        second = _uniform_error(trial.rng(_SECOND_SUPPORT), config.support.translation,
                                config.support.rotation)
    return Setup(W_T_O, image_error, support_error, second, float(alpha), float(delta), float(h), float(d))


@dataclass(frozen=True)
class Touch:
    """One GelSight's reading: the pad pose proprioception reports, ``W_T_S``, its contact patch
    (``None`` when no pixel is in contact: the pad touches the can along a line thinner than a pixel) and the
    depth image the patch came from."""

    W_T_S: gtsam.Pose3
    patch: TactilePatch | None
    image: TactileDepthImage | None = None


@dataclass(frozen=True)
class Observations:
    """What the estimators get: the image estimate ``W_T_I`` and one :class:`Touch` per pad."""

    W_T_I: gtsam.Pose3
    touches: tuple[Touch, ...]


def observe(config: CanConfig, setup: Setup, trial: harness.Trial, *, h: float, pads: int, variant: int = 0
            ) -> Observations:
    """The image estimate and ``pads`` (1 or 2) GelSight readings with the first pad at height ``h``.

    ``variant`` names the depth-noise streams, so a re-planned grasp (the height filter) gets its own.
    """
    check_reach(config)
    radius = can_radius(can_model(config.object))
    W_T_I = setup.W_T_O.compose(thesis_transform(setup.image_error[:3], setup.image_error[3:]))
    SS_T_S = pad_on_can(radius, setup.alpha, setup.delta, h, setup.d)
    placements = [(SS_T_S, setup.support_error)]
    if pads == 2:
        placements.append((opposite_pad(SS_T_S, radius, setup.d), setup.second_support_error))
    touches = []
    for i, (SS_T_Si, error) in enumerate(placements):
        W_T_SS = setup.W_T_O.compose(thesis_transform(error[:3], error[3:]))
        rng = trial.rng(_DEPTH_NOISE, i, variant)
        image = gelsight_image(SS_T_Si.inverse(), config, rng)
        touches.append(Touch(W_T_SS.compose(SS_T_Si), gelsight_patch(image, config), image))
    return Observations(W_T_I, tuple(touches))


def gelsight_image(S_T_O: gtsam.Pose3, config: CanConfig, rng: np.random.Generator) -> TactileDepthImage:
    """The GelSight depth image of the can at ``S_T_O``, on every ``stride``-th pixel."""
    from manipgraph.sim.tactile import render_tactile_depth

    g = config.gelsight
    rows, cols = PAD.image_shape
    return render_tactile_depth(harness.raycaster(can_model(config.object)), S_T_O,
                                (rows // g.stride, cols // g.stride), PAD.pixel_pitch * g.stride, PAD.max_depth,
                                sigma=g.depth_sigma, rng=rng, correlation_length=g.correlation_length)


def gelsight_patch(image: TactileDepthImage, config: CanConfig) -> TactilePatch | None:
    """The contact points ``p_S`` of a GelSight depth image (``None``: fewer than 3 pixels in contact and clear of
    the contact's rim)."""
    from manipgraph.frontends.tactile import depth_image_to_patch

    try:
        return depth_image_to_patch(image, config.gelsight.depth_sigma)
    except MeasurementError:  # fewer than 3 pixels in contact
        return None
