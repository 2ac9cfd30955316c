"""The contract every estimator keeps: its interface, and one policy for a bad factor.

**Interface** (:class:`Estimator`).  The batch smoother, the iSAM2 tracker, the fixed-lag tracker and the
filter baselines take one :class:`~manipgraph.graph.Step` at a time through ``update(step)`` and return an
:class:`~manipgraph.estimators.estimate.Estimate`; ``estimate()`` returns the current one, ``smooth()`` the
whole history solved jointly (the one smoothing call of every estimator).  A step inserts
only new variables: a key inserted before refuses the whole step (:meth:`Admission.new_values`), and an
argument that is not a ``Step`` is refused before anything changes.

**A bad factor** is one that cannot be evaluated where it enters the estimator:

* it uses a key that is neither a variable of the estimator nor inserted by the same step (or one that has
  been marginalised: the factor came too late);
* it expects another type of value than a key holds (a ``BetweenFactorPose2`` on a Pose3), checked before
  GTSAM's "Attempting to retrieve value with key …" (:func:`manipgraph.graph.type_disagreement`);
* its evaluation raises anything (a user factor's callback), or its error — for a Python factor, its
  whitened residual and Jacobian — is non-finite or of the wrong shape at the linearisation point.

Every estimator applies the same policy, here, once: ``on_bad_factor="reject"`` (the default everywhere)
leaves the factor out, records a :class:`~manipgraph.estimators.estimate.Rejection` (``report().rejected``)
and carries on with the rest of the step; ``on_bad_factor="raise"`` raises an
:class:`~manipgraph.errors.EstimationError` naming the factor's family, keys and the reason, before GTSAM
has seen any of the step.  A factor that passed and fails later (inside a GTSAM update, or when it is
relinearised) is treated the same way by the estimator that holds it: rejected and reported, or raised.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from typing import Literal, Protocol, runtime_checkable

import gtsam
import numpy as np

from manipgraph.errors import ConfigError, EstimationError
from manipgraph.estimators.estimate import Estimate, Rejection
from manipgraph.factor import Factor
from manipgraph.graph import Step, describe_failure, evaluation_failure, key_name, type_disagreement

BadFactorPolicy = Literal["reject", "raise"]
# What a GTSAM update or a factor evaluation can raise when a factor fails inside it: a user factor's callback
# may raise anything, and pybind re-raises it as it was.
UPDATE_ERRORS = (Exception,)


@runtime_checkable
class Estimator(Protocol):
    """What every estimator provides (batch smoother, iSAM2 and fixed-lag trackers, filter baselines)."""

    rejected: list[Rejection]

    def update(self, step: Step) -> Estimate:
        """Add one step (new factors, initial values of the variables it introduces); the current estimate."""
        ...

    def estimate(self) -> Estimate:
        """The current estimate (a view that refuses to answer once the estimator has moved on)."""
        ...

    def smooth(self, smoother=None) -> Estimate:
        """Every factor accepted so far solved jointly (by ``smoother``, a BatchSmoother, from the estimator's own
        estimates): the smoothed estimate of the whole history, whatever the estimator keeps online."""
        ...


def calculate_estimate(source, key: int, kind: str):
    """``source.calculateEstimate<kind>(key)`` of an ISAM2 or fixed-lag smoother: one variable, O(1)."""
    return getattr(source, f"calculateEstimate{kind}")(key)


def check_step(step, who: str) -> Step:
    """``step`` if it is a :class:`Step`, else a clear error naming ``who`` (``"IncrementalTracker.update"``)."""
    if not isinstance(step, Step):
        raise EstimationError(f"{who}: expected a manipgraph.estimators.Step(factors, values, stamp), "
                              f"got {type(step).__name__}")
    return step


class Admission:
    """The bad-factor policy of one estimator: checks a factor where it enters and records or raises."""

    def __init__(self, on_bad_factor: BadFactorPolicy = "reject"):
        if on_bad_factor not in ("reject", "raise"):
            raise ConfigError(f"on_bad_factor: must be 'reject' or 'raise', got {on_bad_factor!r}")
        self.policy = on_bad_factor
        self.rejected: list[Rejection] = []

    @staticmethod
    def new_values(step: Step, known: Callable[[int], bool]) -> None:
        """Refuse the whole step if it inserts a key the estimator has seen before."""
        taken = [key_name(k) for k in step.values if known(k)]
        if taken:
            raise EstimationError(f"{', '.join(taken)} {'was' if len(taken) == 1 else 'were'} inserted before; "
                                  "a step inserts only new variables (nothing of this step was added)")

    @staticmethod
    def unknown_key(f: Factor, present: Callable[[int], bool], gone: Callable[[int], bool] = lambda k: False,
                    where: str = "") -> str | None:
        """The reason a factor's key cannot be used: not present and either ``gone`` (marginalised) or never
        inserted; else None."""
        for k in f.keys:
            if not present(k):
                if gone(k):
                    return f"{key_name(k)} has been marginalised{where}; the factor arrived too late"
                return f"{key_name(k)} is neither a variable of this estimator nor inserted by this step"
        return None

    @staticmethod
    def evaluate(f: Factor, point: gtsam.Values, kinds: Mapping[int, str]) -> str | None:
        """Type agreement and evaluation of a factor at ``point`` (which holds all its keys), else the reason."""
        return type_disagreement(f, kinds) or evaluation_failure(f, point)

    @staticmethod
    def linearize(f: Factor, point: gtsam.Values) -> tuple[gtsam.GaussianFactor | None, np.ndarray | None,
                                                            str | None]:
        """A factor's whitened linearisation at ``point`` (exactly its own keys) and its whitened Jacobian
        ``A``, checked for one Jacobian column per tangent dimension and finiteness; else
        ``(None, None, reason)``."""
        try:
            linear = f.factor.linearize(point)
        except UPDATE_ERRORS as exc:
            return None, None, describe_failure(exc)
        A, b = linear.jacobian()
        if A.shape != (f.factor.dim(), point.dim()):
            return None, None, f"whitened Jacobian has shape {A.shape}, expected ({f.factor.dim()}, {point.dim()})"
        # A finite sum means every entry is finite (one pass); a non-finite one may be an overflow: look closer.
        if not math.isfinite(A.sum() + b.sum()) and not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
            return None, None, "non-finite Jacobian or residual at the linearisation point"
        return linear, A, None

    def verdict(self, step: int, f: Factor, reason: str | None) -> bool:
        """True when ``reason`` is None; else reject-and-record (False) or raise, by the policy."""
        if reason is None:
            return True
        rejection = Rejection(step, f.family, f.keys, reason)
        if self.policy == "raise":
            raise EstimationError(rejection.message + " (on_bad_factor='raise')")
        self.rejected.append(rejection)
        return False


# How far a Python factor's variables may move, in its own whitened units, before a tracker linearises it
# again (see whitened_shift): 0.1 σ of what the factor resolves, per direction it observes — on the
# rubiks-like workload the iSAM2 tracker's online estimate then stays within 0.06 σ of the batch optimum
# at every pose (0.15 σ with 1 σ), docs/estimators.md.
RELINEARIZE_SIGMA = 0.1
# The fixed-lag tracker's default: 1 σ, half the Python evaluations per step; within the window its estimate
# of the newest pose matches the full smoother to 0.15 σ (tests/estimators/test_fixed_lag.py).
FIXED_LAG_RELINEARIZE_SIGMA = 1.0


def tangent_delta(a, b) -> np.ndarray:
    """``b ⊖ a`` in the tangent space of ``a`` (``localCoordinates`` for a manifold value, ``b − a`` otherwise)."""
    local = getattr(a, "localCoordinates", None)
    if local is not None:  # a GTSAM manifold value: a float64 vector already
        return local(b)
    return np.atleast_1d(np.asarray(b, dtype=float) - np.asarray(a, dtype=float))


def whitened_shift(A: np.ndarray, linpoint: tuple, current: tuple) -> float:
    """``‖A δ‖``: how much a factor's whitened residual predicts the move ``δ`` of its variables from the
    linearisation point to ``current`` changes it — the move measured in σ of what the factor itself observes,
    per direction (a direction the factor does not see costs nothing; a tightly measured one costs a lot)."""
    move = A @ np.concatenate([tangent_delta(a, b) for a, b in zip(linpoint, current)])
    return math.sqrt(move @ move)
