"""Ray casting against an object model: the one forward model every simulated sensor shares.

Every simulated sensor — the GelSight depth image of the Tiago GelSight thesis
(rays from the pad, "the Open3D raytracing function"), the ToF beams of the
pre-touch Rubik's cube thesis, the rendered silhouettes of SilRef and the depth
clouds the feature matcher is tested on — casts rays against ``model.mesh``
through one :class:`Raycaster`.

Hits are **refined on the model's SDF**: open3d casts against the tessellated
mesh (a 96-section cylinder is off by up to ~15 µm on the can), so each hit is
moved along its ray by Newton steps ``t ← t − d(p)/(∇d·r)``.  For analytic
primitives the hit is then exact to rounding; for a mesh model it lands on the
model's own SDF zero set, so simulated data and the residuals that consume it
agree (:func:`manipgraph.objects.model.first_hits`, which the ICP front-end's
range residual shares).  Three steps are taken (a step can cross an edge of a
box or a can's rim, where one step is not enough).  Grazing rays (|cos
incidence| < 0.05, the outermost silhouette pixels) keep the mesh hit.
"""

from __future__ import annotations

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph import se3
from manipgraph.errors import MeasurementError
from manipgraph.objects.model import ObjectModel, as_points, first_hits, raycasting_scene


class Raycaster:
    """Rays against one object model placed at a pose ``X_T_O`` in the caller's frame X.

    Build it once per model and reuse it (building the open3d scene costs a
    few milliseconds for a primitive, more for a large mesh).
    """

    def __init__(self, model: ObjectModel):
        self.model = model
        self._scene = raycasting_scene(model.mesh)

    def cast(self, X_T_O: gtsam.Pose3, origins_X: ArrayLike, directions_X: ArrayLike
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """First hit along each ray: ``(t (N,), hit (N,) bool, n_X (N, 3))``.

        ``t`` is the distance along the unit direction (``inf`` where ``hit`` is
        False) and ``n_X`` the outward surface normal at the hit (zeros where
        not hit), both in frame X.
        """
        o_X = as_points(origins_X, "origins_X")
        d_X = as_points(directions_X, "directions_X")
        if d_X.shape != o_X.shape:
            raise MeasurementError(f"directions_X must match origins_X: got {d_X.shape} for {o_X.shape}")
        norms = np.linalg.norm(d_X, axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-6):
            raise MeasurementError(f"directions_X must be unit vectors (row {int(np.argmax(np.abs(norms - 1.0)))} "
                                   f"has norm {norms[np.argmax(np.abs(norms - 1.0))]:.6g}); normalise them first")
        O_T_X = X_T_O.inverse()
        o_O = se3.transform_points(O_T_X, o_X)
        d_O = se3.rotate_vectors(O_T_X, d_X)
        t, hit, grad = first_hits(self.model, self._scene, o_O, d_O)
        n_X = np.zeros_like(o_X)
        if hit.any():
            g_unit = grad[hit] / np.maximum(np.linalg.norm(grad[hit], axis=1, keepdims=True), 1e-12)
            n_X[hit] = se3.rotate_vectors(X_T_O, g_unit)
        return t, hit, n_X


def add_noise(t: np.ndarray, hit: np.ndarray, sigma: float, rng: np.random.Generator | None) -> np.ndarray:
    """``t`` with N(0, σ²) added where ``hit`` (seeded by ``rng``; σ = 0 returns ``t`` unchanged)."""
    if sigma < 0 or not np.isfinite(sigma):
        raise MeasurementError(f"sigma must be a finite noise level ≥ 0 m, got {sigma!r}")
    if sigma == 0:
        return t
    if rng is None:
        raise MeasurementError("sigma > 0 needs rng=np.random.default_rng(seed) (every simulation is seeded)")
    out = t.copy()
    out[hit] += rng.normal(0.0, sigma, int(hit.sum()))
    return out
