"""manipgraph — probabilistic state estimation for robotic manipulation.

Vision, tactile, proximity and kinematic measurements become factors in a
GTSAM pose graph tracked over sequential manipulation steps.  Subpackages are
imported lazily (``mg.objects``, ``mg.factors``, …) so that ``import
manipgraph`` has no side effects and stays cheap.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

from manipgraph.errors import (
    ConfigError,
    EstimationError,
    FactorError,
    ManipgraphError,
    MeasurementError,
    ModelError,
    TrialError,
)

__version__ = "0.1.0"

_SUBMODULES = {"se3", "units", "records", "objects", "metrics", "testing", "factors", "frontends", "sim",
               "estimators", "robots", "scenarios", "graph"}
_ATTRS = {"Graph": "manipgraph.graph", "Step": "manipgraph.graph"}

__all__ = [
    "ConfigError", "EstimationError", "FactorError", "Graph", "ManipgraphError", "MeasurementError", "ModelError",
    "Step", "TrialError",
    "estimators", "factors", "frontends", "graph", "metrics", "objects", "records", "robots", "scenarios", "se3", "sim",
    "testing", "units",
]


def __getattr__(name: str):
    if name in _SUBMODULES:
        return importlib.import_module(f"manipgraph.{name}")
    if name in _ATTRS:
        return getattr(importlib.import_module(_ATTRS[name]), name)
    raise AttributeError(f"module 'manipgraph' has no attribute {name!r}")


if TYPE_CHECKING:  # pragma: no cover
    from manipgraph import estimators, factors, frontends, metrics, objects, records, robots, scenarios, se3, units
