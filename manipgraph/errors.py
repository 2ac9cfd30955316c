"""One exception hierarchy for the whole framework.

Every error names the offending field, key or shape and says what to do, so the
CLI can print it as one line (see :mod:`manipgraph.cli`).  Errors are raised
*before* anything reaches GTSAM: a rejected input never corrupts a graph, an
iSAM2 object or a result already on disk.
"""

from __future__ import annotations


class ManipgraphError(Exception):
    """Base class of every error manipgraph raises on purpose."""


class MeasurementError(ManipgraphError, ValueError):
    """A measurement record is invalid: NaN, wrong shape, wrong units, degenerate."""


class ModelError(ManipgraphError, ValueError):
    """An object or robot model cannot be built or queried as asked."""


class ConfigError(ManipgraphError, ValueError):
    """A configuration field is unknown or holds a bad value."""


class EstimationError(ManipgraphError, RuntimeError):
    """An estimator cannot produce an estimate (unknown key, unobservable problem, ...)."""


class FactorError(ManipgraphError, ValueError):
    """A factor was built with inconsistent keys, measurement or noise model."""


class TrialError(ManipgraphError, RuntimeError):
    """Trials of a sweep raised; every other trial is on disk, so re-running the same sweep resumes it."""


class Interrupted(ManipgraphError):
    """The user interrupted a sweep (Ctrl-C / SIGINT); every finished trial is on disk, re-running resumes.

    The CLI exits with status 130 (128 + SIGINT), as shells do, so ``run … && next`` stops."""
