"""Filter baselines on the same measurement stream: an error-state EKF and UKF (filterpy).

For filter-vs-smoother studies (docs/architecture.md "Estimators").  The filter state is
the set of variables of the current step (object pose, gripper pose, …) plus
the ``persistent`` ones (calibration variables such as C(0)); at the end of a
step every other variable is marginalised out — its filtered estimate is kept
in the history and never revised, which is exactly what separates a filter
from a smoother.

No measurement model is written twice: the measurement of a factor is "its
whitened residual is zero" with unit noise, ``R = I``.  The EKF takes the
whitened Jacobian and residual of ``factor.linearize`` at the nominal state;
the UKF evaluates ``factor.whitenedError`` at sigma points
``retract(nominal, δᵢ)``.  A plain UKF update from the vague prior of a new
variable would spread its sigma points over that prior and bias the mean by
the residual's curvature over it; the UKF here is therefore the iterated
posterior-linearisation form (García-Fernández et al., "Posterior
Linearization Filter", IEEE TSP 2015): the sigma points of
``UnscentedKalmanFilter`` sample the EKF posterior, a statistical linear
regression ``h(δ) ≈ A δ + b`` with residual covariance Ω is fitted to them,
and the prior is updated with that model (noise ``I + Ω``).  Both are error-state filters (Sola, "Quaternion
kinematics for the error-state Kalman filter", §5): the filter estimates
the tangent-space error ``δ`` (GTSAM ordering, right perturbation), the
nominal is retracted by it and ``δ`` is reset to zero after every update.

A new variable enters with its initial value and a prior around it of the
observability test's weak standard deviations (1 rad / 1 m) × ``new_sigma_scale``
— broad against the measurements, so the factors, not the prior, place it;
the UKF's small α keeps its sigma points within a few centimetres.  Between / regrasp factors then act as the
process model.  States and measurement functions are 1-D (docs/engine-notes.md).
"""

from __future__ import annotations

from collections import ChainMap
from collections.abc import Sequence
from typing import Literal

import gtsam
import numpy as np
from filterpy.kalman import ExtendedKalmanFilter, MerweScaledSigmaPoints, UnscentedKalmanFilter

from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators.batch import BatchSmoother, smooth_history
from manipgraph.estimators.contract import Admission, BadFactorPolicy, check_step
from manipgraph.estimators.estimate import Estimate, Rejection, Report, residuals
from manipgraph.estimators.observability import tangent_dim, weak_sigmas
from manipgraph.factor import Factor
from manipgraph.graph import Step, key_name, value_at, value_kind

UKF_ALPHA, UKF_BETA, UKF_KAPPA = 1e-2, 2.0, 0.0


class FilterBaseline:
    """Error-state EKF (``kind="ekf"``) or UKF (``"ukf"``) over the current step's variables."""

    def __init__(self, kind: Literal["ekf", "ukf"] = "ekf", *, persistent: Sequence[int] = (),
                 new_sigma_scale: float = 1.0,
                 on_bad_factor: BadFactorPolicy = "reject"):
        if kind not in ("ekf", "ukf"):
            raise ConfigError(f"kind: must be 'ekf' or 'ukf', got {kind!r}")
        if not (np.isfinite(new_sigma_scale) and new_sigma_scale > 0):
            raise ConfigError(f"new_sigma_scale: must be > 0, got {new_sigma_scale!r}")
        self.kind = kind
        self.persistent = frozenset(persistent)
        self._new_scale = float(new_sigma_scale)
        self._keys: list[int] = []
        self._kinds: dict[int, str] = {}
        self._dims: dict[int, int] = {}
        self._nominal = gtsam.Values()
        self._P = np.zeros((0, 0))
        self._history: dict[int, tuple] = {}  # marginalised key → (value, covariance)
        self._factors: list[Factor] = []
        self._admission = Admission(on_bad_factor)  # the bad-factor policy (manipgraph.estimators.contract)
        self.rejected: list[Rejection] = self._admission.rejected
        self._step = 0

    def update(self, step: Step) -> Estimate:
        """Augment with the step's new variables, update with all its factors, marginalise the past."""
        step = check_step(step, "FilterBaseline.update")
        Admission.new_values(step, lambda k: k in self._kinds or k in self._history)
        point = gtsam.Values(self._nominal)
        for key, value in step.values.items():
            point.insert(key, value)
        kinds = {**self._kinds, **{k: value_kind(v) for k, v in step.values.items()}}
        factors = [f for f in step.factors if self._admission.verdict(self._step, f, Admission.unknown_key(
            f, point.exists, lambda k: k in self._history, " (a filter holds the current step's variables only)")
            or Admission.evaluate(f, point, kinds))]
        for key, value in step.values.items():
            self._augment(key, value)
        if factors:
            delta, self._P = self._measurement_update(factors)
            self._nominal = self._nominal.retract(self._vector_values(delta))
            self._P = (self._P + self._P.T) / 2
        self._factors += factors
        self._marginalise(keep=set(step.values) | self.persistent)
        self._step += 1
        return self.estimate()

    def smooth(self, smoother: BatchSmoother | None = None) -> Estimate:
        """Every accepted factor so far solved as one batch problem (``smoother``, default :class:`BatchSmoother()`),
        started from the filtered estimates — the smoother the filter is compared against; the filter itself is
        unchanged."""
        values = {k: value_at(self._nominal, k, self._kinds[k]) for k in self._keys}
        values.update({k: v for k, (v, _) in self._history.items()})
        return smooth_history(self._factors, values, values, smoother)

    def estimate(self) -> Estimate:
        current = {k: (value_at(self._nominal, k, self._kinds[k]), self._block(k, k)) for k in self._keys}
        # The history only ever gains keys that are not in this estimate's state: hold it, don't copy it.
        snapshot = ChainMap(current, self._history)
        kinds = self._kinds
        P, order = self._P.copy(), list(self._keys)
        n_factors = len(self._factors)

        def joint(keys: list[int]) -> np.ndarray:
            if any(k not in order for k in keys):
                raise EstimationError("a filter holds joint covariances only among its current variables "
                                      f"{[key_name(k) for k in order]}")
            idx = np.concatenate([self._index(k, order) for k in keys])
            return P[np.ix_(idx, idx)]

        def report() -> Report:
            values = gtsam.Values()
            for k in snapshot:
                values.insert(k, snapshot[k][0])
            return Report(residuals(self._factors[:n_factors], values), rejected=tuple(self.rejected),
                          solver={"method": self.kind, "state": [key_name(k) for k in order]})

        return Estimate(snapshot, kinds, value=lambda k: snapshot[k][0], covariance=lambda k: snapshot[k][1],
                        joint=joint, report=report)

    # ------------------------------------------------------------------ internals
    def _augment(self, key: int, value) -> None:
        kind = value_kind(value)
        dim = tangent_dim(kind, value)
        sig = weak_sigmas(kind, dim, self._new_scale)
        self._keys.append(key)
        self._kinds[key], self._dims[key] = kind, dim
        self._nominal.insert(key, value)
        n = self._P.shape[0]
        P = np.zeros((n + dim, n + dim))
        P[:n, :n] = self._P
        P[n:, n:] = np.diag(sig ** 2)
        self._P = P

    def _measurement_update(self, factors: list[Factor]) -> tuple[np.ndarray, np.ndarray]:
        P0 = self._P
        H, e0 = self._linearize(factors)
        x, P = _ekf_update(P0, H, e0, np.eye(H.shape[0]))
        if self.kind == "ekf":
            return x, P

        def hx(delta: np.ndarray) -> np.ndarray:
            values = self._nominal.retract(self._vector_values(delta))
            return np.concatenate([np.asarray(f.factor.whitenedError(values), dtype=float) for f in factors])

        # Statistical linear regression of hx over the EKF posterior N(x, P), then one Kalman update of
        # the prior N(0, P0) with the regressed model: sigma points where the posterior is, not where a
        # deliberately vague prior of a new variable would put them.
        n, m = P0.shape[0], H.shape[0]
        ukf = UnscentedKalmanFilter(dim_x=n, dim_z=m, dt=1.0, hx=hx, fx=lambda x_, dt: x_,
                                    points=MerweScaledSigmaPoints(n, alpha=UKF_ALPHA, beta=UKF_BETA, kappa=UKF_KAPPA))
        ukf.x, ukf.P, ukf.Q, ukf.R = x.copy(), P.copy(), np.zeros((n, n)), np.eye(m)
        ukf.predict()
        ukf.update(np.zeros(m))
        Pxz = ukf.K @ ukf.S
        z_mean = -ukf.y
        A = np.linalg.solve(P, Pxz).T
        b = z_mean - A @ x
        Omega = (ukf.S - np.eye(m)) - A @ P @ A.T
        return _ekf_update(P0, A, b, np.eye(m) + (Omega + Omega.T) / 2)

    def _linearize(self, factors: list[Factor]) -> tuple[np.ndarray, np.ndarray]:
        """Stacked whitened Jacobian (columns in state order) and whitened residual at the nominal."""
        n = self._P.shape[0]
        m = sum(f.factor.dim() for f in factors)
        H, e0 = np.zeros((m, n)), np.zeros(m)
        row = 0
        for f in factors:
            A, b = f.factor.linearize(self._nominal).jacobian()
            cols = np.concatenate([self._index(k, self._keys) for k in f.factor.keys()])
            H[row:row + A.shape[0], cols] = A
            e0[row:row + A.shape[0]] = -b  # whitened residual at the nominal: A δ − b ≈ e(δ)
            row += A.shape[0]
        return H, e0

    def _marginalise(self, keep: set[int]) -> None:
        drop = [k for k in self._keys if k not in keep]
        if not drop:
            return
        for k in drop:
            self._history[k] = (value_at(self._nominal, k, self._kinds[k]), self._block(k, k))
        remaining = [k for k in self._keys if k in keep]
        idx = np.concatenate([self._index(k, self._keys) for k in remaining]) if remaining else np.zeros(0, int)
        self._P = self._P[np.ix_(idx, idx)]
        nominal = gtsam.Values()
        for k in remaining:
            nominal.insert(k, value_at(self._nominal, k, self._kinds[k]))
        self._nominal, self._keys = nominal, remaining

    def _index(self, key: int, order: list[int]) -> np.ndarray:
        start = sum(self._dims[k] for k in order[:order.index(key)])
        return np.arange(start, start + self._dims[key])

    def _block(self, a: int, b: int) -> np.ndarray:
        return self._P[np.ix_(self._index(a, self._keys), self._index(b, self._keys))].copy()

    def _vector_values(self, delta: np.ndarray) -> gtsam.VectorValues:
        vv, start = gtsam.VectorValues(), 0
        for k in self._keys:
            d = self._dims[k]
            vv.insert(k, np.asarray(delta[start:start + d], dtype=float))
            start += d
        return vv


def _ekf_update(P0: np.ndarray, H: np.ndarray, h0: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """filterpy EKF update of the error state N(0, P0) with ``h(δ) = h0 + H δ``, measurement 0, noise R."""
    n, m = H.shape[1], H.shape[0]
    ekf = ExtendedKalmanFilter(dim_x=n, dim_z=m)
    ekf.x, ekf.P, ekf.R = np.zeros(n), P0.copy(), R
    ekf.update(np.zeros(m), HJacobian=lambda x: H, Hx=lambda x: h0 + H @ x)
    return np.asarray(ekf.x, dtype=float), np.asarray(ekf.P, dtype=float)
