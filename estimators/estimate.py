"""What every estimator returns: values, 6×6 covariances (body and world frame), and a report.

One interface for all estimators (batch smoother, iSAM2 tracker, fixed-lag
tracker, filter baselines): ``update(step) -> Estimate`` feeds one step, and
``estimate()`` returns the current :class:`Estimate`.  Covariances are in the
variable's own tangent space in GTSAM's ordering — body frame, [ω; v], right
perturbation — and the world-frame views go through
:func:`manipgraph.se3.cov_body_to_world` / :func:`manipgraph.se3.position_covariance_world`.

An estimate of an online estimator is a view of that estimator at the step it
was returned: values and covariances are computed on demand (so a step costs
nothing for variables nobody asks about) and refuse to answer once the
estimator has moved on.
"""

from __future__ import annotations

from collections.abc import Callable, Collection, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np
import scipy.stats

from manipgraph import se3
from manipgraph.errors import EstimationError
from manipgraph.estimators.observability import Unobserved, tangent_dim
from manipgraph.graph import key_name, whitened_residual

# A whitened cost above this χ² quantile of the problem's degrees of freedom (residual rows minus the dimensions
# of what is estimated) is reported: a correct model at its optimum exceeds it once in a thousand solves.
COST_QUANTILE = 0.999
DOWNWEIGHT_K = 1.345  # whitened units: Huber's threshold, beyond which a robust kernel reduces a row's weight
MOSTLY_DOWN = 0.5  # a family with more than this fraction of its rows beyond DOWNWEIGHT_K is flagged


@dataclass(frozen=True)
class FamilyResidual:
    """Whitened χ² contribution of one factor family: its ``factors``, their ``dof`` and ``chi2``.

    ``beyond_k``: the fraction of the rows of its robust and Python factors whose whitened residual exceeds
    ``DOWNWEIGHT_K`` — the rows a Huber kernel at that threshold down-weights (for a tactile patch with
    per-point Huber weights, whose rows come back as ``√w·u``, exactly its points of weight below 1; about 18 %
    for rows that follow their noise model); None where the family has no such factor.  ``robust``: some factor of
    the family has a robust kernel or weights its own rows (:class:`~manipgraph.factor.Factor` ``reweights``), so
    rows beyond ``DOWNWEIGHT_K`` are down-weighted; without one they count in full."""

    factors: int
    dof: int
    chi2: float
    beyond_k: float | None = None
    robust: bool = False

    @property
    def mostly_down(self) -> bool:
        """Whether most of the family's rows are down-weighted: its χ² then understates the disagreement."""
        return self.beyond_k is not None and self.beyond_k > MOSTLY_DOWN


@dataclass(frozen=True)
class Rejection:
    """A factor an online estimator refused (and kept running without)."""

    step: int
    family: str
    keys: tuple[int, ...]
    reason: str

    @property
    def message(self) -> str:
        return f"step {self.step}: {self.family} factor on {[key_name(k) for k in self.keys]} rejected: {self.reason}"


@dataclass(frozen=True)
class Report:
    """Residuals per factor family, unobserved directions, rejected factors, solver facts, and ``warnings``: what
    went wrong in the solve that produced the estimate (no progress, a rising error, an iteration limit reached, a
    cost far above its degrees of freedom), each saying what to do; printed first."""

    residuals: dict[str, FamilyResidual]
    unobserved: tuple[Unobserved, ...] = ()
    rejected: tuple[Rejection, ...] = ()
    solver: dict[str, Any] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def __str__(self) -> str:
        lines = [f"WARNING: {w}" for w in self.warnings]
        lines.append(f"{'family':<20}{'factors':>8}{'dof':>8}{'chi2':>12}{'chi2/dof':>10}")
        for fam, r in sorted(self.residuals.items()):
            lines.append(f"{fam:<20}{r.factors:>8}{r.dof:>8}{r.chi2:>12.4g}{r.chi2 / max(r.dof, 1):>10.3g}")
        lines += [f"{fam}: {100 * r.beyond_k:.0f} % of its rows lie beyond {DOWNWEIGHT_K}σ — " + (
                  "a robust kernel down-weights most of this family, so its χ² understates how far it disagrees"
                  if r.robust else "no robust kernel is set, so they count in full: the family disagrees with the "
                  "estimate (check its σ, or whether the estimate sits in a wrong basin)")
                  for fam, r in sorted(self.residuals.items()) if r.mostly_down]
        lines += [u.message for u in self.unobserved] + [r.message for r in self.rejected]
        lines += [f"{k}: {v}" for k, v in self.solver.items()]
        return "\n".join(lines)


class Estimate:
    """Current estimate of every variable with its marginal covariance.

    Built by an estimator from callables: ``value(key)``, ``covariance(key)``
    (tangent-space marginal), ``joint(keys)`` (joint marginal, blocks in the
    order of ``keys``), ``report()``; ``fresh()`` is False once the estimator
    has moved past the state this estimate describes.  ``keys`` is held, not
    copied (an online estimator passes its own key map: building an estimate
    costs O(1), whatever the length of the sequence).
    """

    def __init__(self, keys: Collection[int], kinds: Mapping[int, str], *, value: Callable[[int], Any],
                 covariance: Callable[[int], np.ndarray], joint: Callable[[list[int]], np.ndarray],
                 report: Callable[[], Report], fresh: Callable[[], bool] = lambda: True):
        self._keys = keys
        self._kinds = kinds
        self._value, self._covariance, self._joint, self._report, self._fresh = value, covariance, joint, report, fresh

    def keys(self) -> list[int]:
        return sorted(self._keys)

    def __contains__(self, key: int) -> bool:
        return key in self._keys

    def value(self, key: int):
        self._check(key)
        return self._value(key)

    def pose(self, key: int) -> gtsam.Pose3:
        self._check(key)
        if self._kinds[key] != "Pose3":
            raise EstimationError(f"{key_name(key)} is a {self._kinds[key]}, not a pose; "
                                  f"use estimate.value({key_name(key)})")
        return self._value(key)

    def covariance(self, key: int) -> np.ndarray:
        """Marginal covariance in the variable's tangent space (6×6 body frame, [ω; v], for a pose)."""
        self._check(key)
        return np.asarray(self._covariance(key), dtype=float)

    def covariance_world(self, key: int) -> np.ndarray:
        """6×6 covariance of a pose in the world (left-perturbation) frame."""
        return se3.cov_body_to_world(self.pose(key), self.covariance(key))

    def position_covariance_world(self, key: int) -> np.ndarray:
        """3×3 covariance of a pose's origin in world coordinates."""
        return se3.position_covariance_world(self.pose(key), self.covariance(key))

    def joint_covariance(self, keys: Sequence[int]) -> np.ndarray:
        """Joint marginal covariance of ``keys`` (blocks in the order given)."""
        keys = list(keys)
        for k in keys:
            self._check(k)
        return np.asarray(self._joint(keys), dtype=float)

    def in_hand(self, gripper: int, obj: int) -> tuple[gtsam.Pose3, np.ndarray]:
        """The object pose in the holding gripper, ``G_T_O = W_T_G⁻¹ W_T_O`` (``H(t) = G(t)⁻¹ X(t)`` of the keys
        table), with its 6×6 covariance in the body frame of ``G_T_O`` ([ω; v]).  The covariance is propagated
        from the *joint* marginal of ``gripper`` and ``obj`` — the two are correlated through the kinematic and
        contact factors, and their separate marginals would overstate the in-hand uncertainty — with the
        first-order map of right perturbations ``ξ_H = −Ad(G_T_O⁻¹) ξ_G + ξ_X`` (Solà et al., "A micro Lie theory
        for state estimation in robotics", eqs. 59–60)."""
        W_T_G, W_T_O = self.pose(gripper), self.pose(obj)
        G_T_O = W_T_G.between(W_T_O)
        J = np.hstack([-G_T_O.inverse().AdjointMap(), np.eye(6)])
        P = self.joint_covariance([gripper, obj])
        cov = J @ P @ J.T
        return G_T_O, (cov + cov.T) / 2

    def values(self, keys: Sequence[int] | None = None) -> gtsam.Values:
        """The estimated values (all keys, or ``keys``) as a gtsam.Values."""
        out = gtsam.Values()
        for k in self.keys() if keys is None else keys:
            out.insert(k, self.value(k))
        return out

    def report(self) -> Report:
        self._check(None)
        return self._report()

    def _check(self, key: int | None) -> None:
        if not self._fresh():
            raise EstimationError("this estimate is stale: its estimator has been updated since; "
                                  "call estimator.estimate() again")
        if key is not None and key not in self._keys:
            raise EstimationError(f"{key_name(key)} is not a variable of this estimate (unknown or marginalised out)")


def cost_bound(dof: int) -> float:
    """The ``COST_QUANTILE`` χ² quantile of ``dof`` degrees of freedom (an exactly determined problem, dof 0,
    is held to that of 1: its optimum has cost 0)."""
    return float(scipy.stats.chi2.ppf(COST_QUANTILE, max(dof, 1)))


def cost_warning(cost: float, dof: int, remedy: str) -> str | None:
    """The warning for a whitened cost ``Σ‖r‖²`` far above its ``dof`` (:func:`cost_bound`), else None."""
    bound = cost_bound(dof)
    if not cost > bound:
        return None
    return (f"the whitened cost at the estimate, {cost:.4g}, is far above its {dof} degrees of freedom "
            f"({100 * COST_QUANTILE:g} % bound {bound:.4g}): the estimate may sit in a wrong basin or a σ is too "
            f"small — see the χ² per family; {remedy}")


def degrees_of_freedom(factors: Sequence, kinds: Mapping[int, str], values: gtsam.Values,
                       unobserved: Sequence[Unobserved]) -> int:
    """Residual rows of ``factors`` minus the tangent dimensions of the variables ``kinds`` estimates (directions
    held only by a weak prior, ``unobserved``, are not estimated)."""
    return (sum(f.factor.dim() for f in factors) + sum(len(u.directions) for u in unobserved)
            - sum(tangent_dim(kind, getattr(values, f"at{kind}")(k)) for k, kind in kinds.items()))


def diagnoses(factors: Sequence, values: gtsam.Values) -> tuple[str, ...]:
    """What the factors with a ``diagnose`` (:class:`~manipgraph.factor.Factor`) say about their linearisation at
    ``values``: one warning each, for the report."""
    out = []
    for f in factors:
        if f.diagnose is not None and all(values.exists(k) for k in f.keys):
            said = f.diagnose(values)
            if said:
                out.append(said)
    return tuple(out)


def marginals_joint(marginals: gtsam.Marginals, keys: list[int]) -> np.ndarray:
    """Joint covariance of ``keys`` from gtsam.Marginals, blocks in the order of ``keys``."""
    kv = gtsam.KeyVector(keys)
    return marginals.jointMarginalCovariance(kv).fullMatrix()


def residuals(factors: Sequence, values: gtsam.Values) -> dict[str, FamilyResidual]:
    """Whitened χ² per family of the family-tagged ``factors`` at ``values``: each factor's
    :func:`~manipgraph.graph.whitened_chi2` summed, with the family's residual dimension and, over its robust
    and Python factors' rows, the fraction beyond ``DOWNWEIGHT_K`` (``FamilyResidual.beyond_k``).

    The built-in factors of a family without a robust kernel are summed by GTSAM in one call (twice the error of a
    graph of them: for a Gaussian noise model ``error = ½‖whitened error‖²``), so that an online tracker's
    χ² per step costs little more than its Python factors' own evaluations; a robust factor is whitened
    by the Gaussian part of its model, one at a time."""
    groups: dict[str, list[gtsam.NonlinearFactor]] = {}
    tagged: dict[str, list] = {}
    for f in factors:
        groups.setdefault(f.family, []).append(f.factor)
        tagged.setdefault(f.family, []).append(f)
    out = {}
    for family, members in groups.items():
        gaussian = gtsam.NonlinearFactorGraph()
        chi2, rows, beyond = 0.0, 0, 0
        reweighted = any(f.reweights for f in tagged[family])
        for factor in members:
            robust = isinstance(getattr(factor, "noiseModel", lambda: None)(), gtsam.noiseModel.Robust)
            reweighted |= robust
            e = whitened_residual(factor, values) if robust or isinstance(factor, gtsam.CustomFactor) else None
            if e is None:
                gaussian.add(factor)
                continue
            chi2 += float(e @ e)
            rows += len(e)
            beyond += int(np.count_nonzero(np.abs(e) > DOWNWEIGHT_K))
        chi2 += 2.0 * float(gaussian.error(values))
        out[family] = FamilyResidual(len(members), sum(factor.dim() for factor in members), chi2,
                                     beyond / rows if rows else None, reweighted)
    return out
