"""The sensor chain: points fixed in a sensor frame, carried into the object frame, against the SDF.

A tactile contact, a tactile patch point and a proximity hit or free-space
sample are all points ``p_S`` fixed in a sensor frame S.  Through the chain

    p_O = O_T_S · p_S,    O_T_S = W_T_O⁻¹ · W_T_G · G_T_S

they land in the object frame O, where the object model's signed distance
``d(p_O)`` (positive outside, metres) says how far they are from the surface.
The gripper pose ``W_T_G`` (key G) and the object pose ``W_T_O`` (key X) are
variables; the sensor mount ``G_T_S`` is either fixed (a :class:`gtsam.Pose3`)
or a third Pose3 variable (key S, an uncertain mount).

Jacobians.  Every surface residual depends on the variables only through the
relative pose ``O_T_S``.  A residual's Jacobian ``J_T`` with respect to a right
perturbation of ``O_T_S`` (ξ = [ω; v]) gives each key's block by the adjoint
(right perturbations of each pose in the chain):

* gripper ``W_T_G Exp(ξ)``:  ``O_T_S Exp(Ad(S_T_G) ξ)``   →  ``J_G = J_T Ad(S_T_G)``
* object  ``W_T_O Exp(ξ)``:  ``O_T_S Exp(−Ad(S_T_O) ξ)``  →  ``J_X = −J_T Ad(S_T_O)``
* mount   ``G_T_S Exp(ξ)``:  ``O_T_S Exp(ξ)``             →  ``J_S = J_T``

For a signed distance, ``J_T = ∇dᵀ ∂(O_T_S p_S)/∂ξ = ∇dᵀ [−R_OS [p_S]×, R_OS]``
(the point Jacobian of :func:`manipgraph.se3.transform_points`), which
:meth:`SensorPoints.rows` evaluates as ``[p_S × g_S, g_S]`` with
``g_S = R_OSᵀ ∇d``, mapped to every key, in one compiled pass over the points
(:func:`manipgraph.kernels.surface_rows`) instead of forming the (N, 3, 6)
point Jacobians: the same numbers (checked against
:func:`manipgraph.se3.relative_points` in ``tests/factors/test_tactile_contact.py``)
at a fraction of the cost for a 1,000-point patch.  Observability is whatever these rows span:
coplanar contacts or a flat patch constrain exactly the directions they
observe, with no special casing.
"""

from __future__ import annotations

from typing import NamedTuple

import gtsam
import numpy as np

from manipgraph import kernels, se3
from manipgraph import validate as V
from manipgraph.errors import FactorError
from manipgraph.factor import check_key

POSE_DIM = se3.POSE_DIM


class Frames(NamedTuple):
    """The chain at one set of values: ``O_T_S`` and the adjoints that map ``J_T`` to each key.

    ``adjoints_T`` stacks the transposed maps of all keys, (6·K, 6):
    ``[J_1ᵀ; …; J_Kᵀ] = adjoints_T J_Tᵀ`` in one product.
    """

    O_T_S: gtsam.Pose3
    R_OS: np.ndarray
    t_OS: np.ndarray
    adjoints_T: np.ndarray

    def to_keys(self, J_T: np.ndarray) -> list[np.ndarray]:
        """Each key's Jacobian block (M, 6) from ``J_T`` (M, 6) w.r.t. a right perturbation of ``O_T_S``."""
        stacked = self.adjoints_T @ J_T.T
        return [stacked[i:i + POSE_DIM].T for i in range(0, stacked.shape[0], POSE_DIM)]


class SensorChain:
    """Keys and mount of a sensor on a gripper observing an object: ``W_T_G`` (G), ``W_T_O`` (X), ``G_T_S``.

    ``mount`` is the sensor pose on the gripper: a :class:`gtsam.Pose3` held
    fixed, or the key of a Pose3 variable when the mount itself is uncertain
    (a hand-eye or finger-offset calibration).  ``keys`` is ``(G, X)`` or
    ``(G, X, S)``; every key is a pose (6 columns).
    """

    def __init__(self, family: str, G_key, X_key, mount):
        keys = [check_key(G_key, "G_key", family), check_key(X_key, "X_key", family)]
        if isinstance(mount, gtsam.Pose3):
            V.pose(mount, f"{family}: mount", error=FactorError, quantity=V.LOCAL_LENGTH)
            self.G_T_S: gtsam.Pose3 | None = mount
            self._Ad_SG_T = np.ascontiguousarray(se3.adjoint(mount.inverse()).T)
        elif isinstance(mount, (int, np.integer)) and not isinstance(mount, (bool, np.bool_)):
            keys.append(check_key(mount, "mount", family))
            self.G_T_S = None
        else:
            raise FactorError(f"{family}: mount must be the sensor pose on the gripper G_T_S as a gtsam.Pose3 "
                              f"(fixed) or the key of a Pose3 variable (uncertain mount), got {type(mount).__name__}")
        if len(set(keys)) != len(keys):
            names = [gtsam.DefaultKeyFormatter(k) for k in keys]
            raise FactorError(f"{family}: keys {names} (gripper, object{', mount' if len(keys) == 3 else ''}) "
                              "must be distinct variables")
        self.keys = tuple(keys)
        self.dims = (POSE_DIM,) * len(keys)

    def frames(self, values: gtsam.Values) -> Frames:
        """The chain at ``values``."""
        W_T_O = values.atPose3(self.keys[1])
        G_T_S = self.G_T_S if self.G_T_S is not None else values.atPose3(self.keys[2])
        O_T_S = W_T_O.between(values.atPose3(self.keys[0])).compose(G_T_S)
        adjoints_T = np.empty((POSE_DIM * len(self.keys), POSE_DIM))
        adjoints_T[:POSE_DIM] = self._Ad_SG_T if self.G_T_S is not None else se3.adjoint(G_T_S.inverse()).T
        np.negative(O_T_S.inverse().AdjointMap().T, out=adjoints_T[POSE_DIM:2 * POSE_DIM])
        if self.G_T_S is None:
            adjoints_T[2 * POSE_DIM:] = np.eye(POSE_DIM)
        M = O_T_S.matrix()
        return Frames(O_T_S, M[:3, :3], M[:3, 3], adjoints_T)


class SensorPoints:
    """(N, 3) points fixed in the sensor frame S of a :class:`SensorChain`.

    They are stored coordinate-major, (3, N), for the compiled loops of
    :mod:`manipgraph.kernels` that carry them into the object frame and form
    their Jacobian rows.
    """

    def __init__(self, p_S: np.ndarray):
        self._S = np.ascontiguousarray(np.asarray(p_S, dtype=float).T)
        self._ones = np.ones(self._S.shape[1])

    def in_object(self, frames: Frames) -> np.ndarray:
        """``p_O = O_T_S p_S`` (N, 3) at the chain's current frames."""
        p_O = np.empty((self._S.shape[1], 3))
        kernels.transform_points(frames.R_OS, frames.t_OS, self._S, p_O)
        return p_O

    def rows(self, frames: Frames, g_O: np.ndarray, scale: np.ndarray | None = None) -> list[np.ndarray]:
        """Jacobian blocks (N, 6) per key of N scalar residuals ``r_i(p_O,i)`` with gradients ``g_O = ∂r/∂p_O`` (N, 3).

        ``scale`` (N,) multiplies each row (the square-root IRLS weights of a robust patch); None is 1.
        """
        out = np.empty((frames.adjoints_T.shape[0], self._S.shape[1]))
        kernels.surface_rows(frames.R_OS, self._S, g_O, self._ones if scale is None else scale, frames.adjoints_T, out)
        return [out[i:i + POSE_DIM].T for i in range(0, out.shape[0], POSE_DIM)]
