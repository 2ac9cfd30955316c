"""Proximity range factor: beams of a ToF / IR proximity sensor on the gripper hit the object, and pass freely before.

Variables: gripper pose ``W_T_G`` (key G), object pose ``W_T_O`` (key X), and
optionally an uncertain mount ``G_T_S`` (key S).  Measurement:
:class:`manipgraph.records.ProximityBeams` — per beam an origin ``o``, a unit
direction ``d`` (sensor frame), a range ``r`` and whether anything returned.
It covers the optical time-of-flight pre-touch sensor of the pre-touch Rubik's
cube thesis (millimetre accuracy at 1–10 cm) and the finger-embedded infrared
proximity sensors of the RGB-D/proximity thesis (ranges from their
calibration curve); both theses register the hit points to the model with ICP,
here each beam is its own rows of one factor.

Residual rows, all in metres:

* one per **returned** beam — ``d_sdf(o + r·d)``: the hit point lies on the
  surface (σ = ``beams.sigma``).  σ is the hit point's distance to the surface,
  which equals the range noise at normal incidence and overstates it (is
  conservative) by ``1/|cos θ|`` at incidence angle θ;
* ``free_samples`` per beam — a hinge ``max(0, free_margin − d_sdf(q_j))`` at
  points ``q_j = o + t_j·d``, ``t_j = L·j/free_samples`` (j = 1…free_samples):
  the beam crossed free space up to ``L = r − free_gap`` before its hit, or up to
  ``L = max_range`` when nothing returned ("no return": hinges only).  The
  hinge is 0, with zero Jacobian rows, while a sample is outside the object, so
  the residual dimension is fixed at construction whatever the state.
  σ = ``sigma_free`` (default ``beams.sigma``).

Jacobians are analytic through :class:`~manipgraph.chain.SensorPoints`:
every hit and sample is a fixed point of the sensor frame.
"""

from __future__ import annotations

import gtsam
import numpy as np

from manipgraph.chain import SensorChain, SensorPoints
from manipgraph.errors import FactorError
from manipgraph.factors.base import (
    Factor,
    RobustKind,
    check_model,
    check_positive,
    check_record,
    custom_factor,
    noise_model,
)
from manipgraph.records import ProximityBeams

PROXIMITY_RANGE = "proximity_range"


def free_space_samples(beams: ProximityBeams, free_samples: int, free_gap: float) -> np.ndarray:
    """(B·free_samples, 3) sensor-frame points where each beam crossed free space, beam-major."""
    length = np.where(beams.returned, np.maximum(beams.range - free_gap, 0.0), beams.max_range)
    t = length[:, None] * (np.arange(1, free_samples + 1) / free_samples)[None, :]
    return (beams.origin_S[:, None, :] + t[:, :, None] * beams.direction_S[:, None, :]).reshape(-1, 3)


def proximity_range(G_key: int, X_key: int, beams: ProximityBeams, model, *, mount: gtsam.Pose3 | int,
                    free_samples: int = 4, free_gap: float | None = None, free_margin: float = 0.0,
                    sigma_free: float | None = None, robust: RobustKind | None = None,
                    robust_k: float = 1.345) -> Factor:
    """Hit points on the surface and free space along every beam of one proximity reading.

    ``free_gap`` (metres, default ``3·beams.sigma``) is the stretch before each
    hit left out of the free-space claim so that range noise does not trip the
    hinges; ``free_margin`` (metres, ≥ 0) asks samples to stay that far
    outside; ``free_samples`` ≥ 0 samples per beam (0: hits only).
    """
    check_record(beams, ProximityBeams, PROXIMITY_RANGE, "beams")
    chain = SensorChain(PROXIMITY_RANGE, G_key, X_key, mount)
    check_model(model, PROXIMITY_RANGE)
    if isinstance(free_samples, bool) or not isinstance(free_samples, (int, np.integer)) or free_samples < 0:
        raise FactorError(f"{PROXIMITY_RANGE}: free_samples must be an int ≥ 0, got {free_samples!r}")
    gap = 3.0 * beams.sigma if free_gap is None else float(free_gap)
    if not np.isfinite(gap) or gap < 0.0:
        raise FactorError(f"{PROXIMITY_RANGE}: free_gap must be a finite distance ≥ 0 m, got {free_gap!r}")
    margin = float(free_margin)
    if not np.isfinite(margin) or margin < 0.0:
        raise FactorError(f"{PROXIMITY_RANGE}: free_margin must be a finite distance ≥ 0 m, got {free_margin!r}")
    s_free = beams.sigma if sigma_free is None else check_positive(sigma_free, "sigma_free", PROXIMITY_RANGE)
    returned = beams.returned
    n_hit = int(returned.sum())
    hits_S = beams.origin_S[returned] + beams.range[returned, None] * beams.direction_S[returned]
    free_S = free_space_samples(beams, int(free_samples), gap)
    if n_hit + len(free_S) == 0:
        raise FactorError(f"{PROXIMITY_RANGE}: no beam returned and free_samples is 0 — the factor would have no rows; "
                          "set free_samples ≥ 1 to use the no-return readings")
    points = SensorPoints(np.concatenate([hits_S, free_S]))
    sigmas = np.concatenate([np.full(n_hit, beams.sigma), np.full(len(free_S), s_free)])
    noise = noise_model(sigmas=sigmas, robust=robust, robust_k=robust_k, field=f"{PROXIMITY_RANGE} noise")

    def evaluate(values: gtsam.Values, want_H: bool):
        frames = chain.frames(values)
        p_O = points.in_object(frames)
        d, grad = model.sdf_and_gradient_unchecked(p_O)
        hinge = np.maximum(margin - d[n_hit:], 0.0)
        r = np.concatenate([d[:n_hit], hinge])
        if not want_H:
            return r, None
        g = grad.copy()
        g[n_hit:] *= np.where(hinge > 0.0, -1.0, 0.0)[:, None]
        return r, points.rows(frames, g)

    return custom_factor(chain.keys, chain.dims, noise, evaluate, PROXIMITY_RANGE)
