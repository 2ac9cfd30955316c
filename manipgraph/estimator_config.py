"""Which estimator runs, and with what settings: one schema for every scenario and for the rig file.

:class:`EstimatorConfig` names the estimator by ``kind`` and holds one section of settings per estimator family;
:func:`manipgraph.estimators.config.get_estimator` builds it.  The kinds:

* batch smoothers (:class:`~manipgraph.estimators.BatchSmoother`): ``lm`` (Levenberg–Marquardt),
  ``gauss_newton``, ``dogleg`` (Powell's dogleg), ``gnc`` (graduated non-convexity) — section ``batch``;
* ``isam2`` (:class:`~manipgraph.estimators.IncrementalTracker`) — section ``isam2``;
* ``fixed_lag`` (:class:`~manipgraph.estimators.FixedLagTracker`) — section ``fixed_lag``;
* ``ekf``, ``ukf`` (:class:`~manipgraph.estimators.FilterBaseline`) — section ``filter``.

Every whole-history solve that is not the estimator itself — the smoothed trajectory of ``manipgraph track``,
``smooth()`` of an online estimator, a scenario's batch method beside its online one, a per-step initial fit —
is a batch smoother of method ``smoother`` (or of ``kind`` itself when that is a batch method) with the
``batch`` section's settings.

A scenario or the rig declares its own default (:func:`estimator_field`); keys given on top of it — ``--set
estimator.kind=fixed_lag``, ``--set estimator.batch.max_iterations=20``, a rig's ``estimator: {kind: ekf}`` —
change only those keys, so switching the kind keeps the scenario's settings of every section.  The section
defaults are the estimator classes' own (a test holds them equal).

This is the core's schema (the rig file in :mod:`manipgraph.io.rig` uses it); it imports no estimator.
"""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, BeforeValidator, ConfigDict, Field

from manipgraph.overrides import merge

BatchKind = Literal["lm", "gauss_newton", "dogleg", "gnc"]
Kind = Literal["lm", "gauss_newton", "dogleg", "gnc", "isam2", "fixed_lag", "ekf", "ukf"]
BATCH_KINDS: tuple[str, ...] = ("lm", "gauss_newton", "dogleg", "gnc")
KINDS: tuple[str, ...] = (*BATCH_KINDS, "isam2", "fixed_lag", "ekf", "ukf")


class _Section(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


class BatchSettings(_Section):
    """The batch smoother (``kind`` lm / gauss_newton / dogleg / gnc, and every whole-history solve)."""

    max_iterations: int = Field(100, ge=1, le=10000, description="optimiser iterations")
    relative_tol: float = Field(1e-5, ge=0, lt=1, description="relative error decrease that ends the solve")
    absolute_tol: float = Field(1e-5, ge=0, description="absolute error decrease that ends the solve")
    check_observability: bool = Field(True, description=(
        "look for unobserved directions first and hold them by a weak prior (estimators.observability)"))
    known_inliers: tuple[str, ...] = Field(("anchor", "odometry"), description=(
        "gnc: factor families never down-weighted (by default a pose graph's gauge prior and odometry chain)"))
    gnc_inlier_probability: float = Field(0.99, gt=0, lt=1, description="gnc: χ² quantile of an inlier")


class Isam2Settings(_Section):
    """The iSAM2 tracker (``kind=isam2``; estimators.incremental)."""

    relinearize_threshold: float | tuple[float, float] = Field((0.05, 0.01), description=(
        "iSAM2's relinearisation threshold of the built-in factors: one value or (rotation rad, translation m)"))
    relinearize_skip: int = Field(10, ge=1, le=1000, description="updates between iSAM2's relinearisation checks")
    python_relinearize_skip: int = Field(1, ge=1, le=1000, description=(
        "updates between the tracker's checks of its linearised Python factors"))
    wildfire_threshold: float = Field(0.001, ge=0, description="iSAM2's partial back-substitution threshold")
    partial_relinearization_check: bool = Field(True, description=(
        "look for variables to relinearise from the Bayes tree's root down only"))
    relinearize_sigma: float = Field(0.1, ge=0, description=(
        "σ (of what a Python factor observes) its variables may move before it is linearised again"))
    step_iterations: int = Field(3, ge=0, le=100, description=(
        "further iSAM2 updates a step may take while Python factors are linearised again"))


class FixedLagSettings(_Section):
    """The fixed-lag tracker (``kind=fixed_lag``; estimators.fixed_lag)."""

    lag: float = Field(5.0, gt=0, description="s: variables older than this leave the window (marginalised)")
    backend: Literal["incremental", "batch"] = Field("incremental", description=(
        "GTSAM's IncrementalFixedLagSmoother (iSAM2 inside) or BatchFixedLagSmoother (LM over the window)"))
    relinearize_threshold: float = Field(1e-3, ge=0, description="GTSAM's threshold of the built-in factors")
    relinearize_sigma: float = Field(1.0, ge=0, description=(
        "σ (of what a Python factor observes) its variables may move before it is linearised again"))


class FilterSettings(_Section):
    """The error-state EKF / UKF (``kind=ekf`` / ``ukf``; estimators.filters)."""

    new_sigma_scale: float = Field(1.0, gt=0, description=(
        "a new variable's prior: the observability test's weak σ (1 rad / 1 m) times this"))


class EstimatorConfig(_Section):
    """The estimator: its ``kind`` and the settings of each family (module docstring)."""

    kind: Kind = Field("lm", description=f"the estimator: one of {', '.join(KINDS)}")
    smoother: BatchKind = Field("lm", description=(
        "batch method of every whole-history solve that is not the estimator itself (the smoothed output, "
        "smooth() of an online estimator, initial fits); a batch kind is its own smoother"))
    linearize_python: Literal["tracker", "gtsam"] = Field("tracker", description=(
        "isam2 / fixed_lag: Python factors enter GTSAM as their linearisation, relinearised by the tracker "
        "('tracker'), or as themselves ('gtsam': GTSAM re-evaluates them at every relinearisation)"))
    on_bad_factor: Literal["reject", "raise"] = Field("reject", description=(
        "a factor that cannot be evaluated: left out and reported, or an EstimationError"))
    batch: BatchSettings = BatchSettings()
    isam2: Isam2Settings = Isam2Settings()
    fixed_lag: FixedLagSettings = FixedLagSettings()
    filter: FilterSettings = FilterSettings()

    @property
    def batch_method(self) -> str:
        """The method of a whole-history batch solve: ``kind`` when it is a batch method, else ``smoother``."""
        return self.kind if self.kind in BATCH_KINDS else self.smoother


def on_top_of(default: EstimatorConfig, given: Any) -> Any:
    """The keys ``given`` (a mapping; a bare string is the kind: ``--set estimator=ekf``) applied on top of
    ``default``'s; anything else is returned unchanged for validation to name."""
    if isinstance(given, str):
        given = {"kind": given}
    return merge(default.model_dump(), given) if isinstance(given, dict) else given


def estimator_field(default: EstimatorConfig, description: str = "the estimator (docs/estimators.md)") -> Any:
    """The type of a config field holding an :class:`EstimatorConfig` that defaults to ``default`` and applies the
    keys it is given on top of it (:func:`on_top_of`): ``CanEstimator = estimator_field(DEFAULT)``, then
    ``estimator: CanEstimator`` in the config class."""
    return Annotated[EstimatorConfig, BeforeValidator(lambda given: on_top_of(default, given)),
                     Field(default, description=description)]
