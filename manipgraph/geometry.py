"""Ray–box geometry: where a ray from a camera centre enters a box.

One implementation for the two sides of the same occlusion: the simulator hides the object pixels whose ray
meets a finger of the gripper first (:func:`manipgraph.sim.templates.camera_mask`), and the silhouette factor
(:func:`manipgraph.factors.silhouette.silhouette`, ``occluders=``) excuses the model samples that the same boxes
hide — so the estimator's visibility is the simulator's, not an approximation of it.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from manipgraph import se3
from manipgraph import validate as V
from manipgraph.errors import ManipgraphError, MeasurementError


@dataclass(frozen=True)
class OrientedBox:
    """A box in frame A: centre ``centre_A`` (m), axes the columns of ``R_A_B``, half extents ``half`` (m)."""

    R_A_B: np.ndarray
    centre_A: np.ndarray
    half: np.ndarray

    def entry(self, o_A: np.ndarray, d_A: np.ndarray) -> np.ndarray:
        """Distance along each unit ray ``o_A + t d_A`` (one origin, (N, 3) directions) at which it enters the
        box; 0 from inside, ``inf`` where it misses (the slab method, Kay & Kajiya 1986)."""
        o_B = (np.asarray(o_A, float) - self.centre_A) @ self.R_A_B
        d_B = np.asarray(d_A, float) @ self.R_A_B
        with np.errstate(divide="ignore", invalid="ignore"):
            t1, t2 = (-self.half - o_B) / d_B, (self.half - o_B) / d_B
        grazing = np.isnan(t1) | np.isnan(t2)  # a ray in a face's plane: that slab does not bound it
        lo = np.where(grazing, -np.inf, np.minimum(t1, t2)).max(axis=1)
        hi = np.where(grazing, np.inf, np.maximum(t1, t2)).min(axis=1)
        return np.where((lo <= hi) & (hi > 0.0), np.maximum(lo, 0.0), np.inf)

    def hides(self, q: np.ndarray) -> np.ndarray:
        """Boolean (N,): points ``q`` (frame A) whose ray from A's origin enters the box before reaching them."""
        n = np.linalg.norm(q, axis=1)
        return self.entry(np.zeros(3), q / np.maximum(n, 1e-12)[:, None]) < n

    def expressed_in(self, B_T_A: gtsam.Pose3) -> OrientedBox:
        """The same box in frame B."""
        return OrientedBox(se3.rotation(B_T_A) @ self.R_A_B, B_T_A.transformFrom(self.centre_A), self.half)

    def checked(self, name: str, error: type[ManipgraphError] = MeasurementError) -> OrientedBox:
        """A validated float copy: ``R_A_B`` a rotation, ``centre_A`` and ``half`` finite (3,), ``half`` > 0;
        every refusal an ``error`` naming ``name.field``."""
        R = V.array(self.R_A_B, f"{name}.R_A_B", (3, 3), error=error)
        V.rotation_matrix(R, f"{name}.R_A_B", error)
        centre = V.array(self.centre_A, f"{name}.centre_A", (3,), error=error)
        half = V.array(self.half, f"{name}.half", (3,), error=error)
        if not np.all(half > 0.0):
            raise error(f"{name}.half: half extents must be > 0 m, got {half.tolist()}")
        return OrientedBox(R, centre, half)
