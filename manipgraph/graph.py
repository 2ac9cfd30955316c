"""The user-facing problem container: factors + initial values + what each key means.

A :class:`Graph` is what a user builds and hands to an estimator
(``mg.estimators.BatchSmoother().solve(graph)``); a :class:`Step` is the slice
of a graph that arrives at one manipulation step or sensor frame (new factors
and initial values of the new variables) and is what the online estimators
consume (``tracker.update(step)``).

Everything is validated here, before GTSAM sees it: a factor must be a
:class:`manipgraph.factor.Factor` (family-tagged) or a raw
:class:`gtsam.NonlinearFactor` (family ``"gtsam"``); a value must be finite; a
key is inserted once; every key a factor uses must have an initial value, and
every factor's error must be finite there (a NaN measurement in a built-in
GTSAM factor is otherwise silently optimised).  Errors name the key with
:func:`gtsam.DefaultKeyFormatter` (``x3``).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from manipgraph.errors import EstimationError, FactorError, MeasurementError
from manipgraph.factor import Factor

Value = gtsam.Pose3 | gtsam.Rot3 | np.ndarray | float

# What the keys of docs/architecture.md "Keys" stand for, by symbol character.
_MEANINGS = {
    "x": "object pose in the world at step {i} (W_T_O)",
    "g": "holding-gripper pose at step {i} (W_T_G)",
    "h": "in-hand object pose at step {i} (G_T_O)",
    "c": "camera extrinsic {i} (W_T_C)",
    "b": "kinematic bias / offset of arm {i}",
}


def key_name(key: int) -> str:
    """``x3`` for ``X(3)``: the name every error message uses."""
    return gtsam.DefaultKeyFormatter(key)


def as_factor(factor: Factor | gtsam.NonlinearFactor) -> Factor:
    """A family-tagged factor; a raw GTSAM factor gets the family ``"gtsam"``."""
    if isinstance(factor, Factor):
        return factor
    if isinstance(factor, gtsam.NonlinearFactor):
        return Factor("gtsam", factor)
    raise FactorError(f"expected a manipgraph.factor.Factor or a gtsam.NonlinearFactor, got {type(factor).__name__}")


def check_value(key: int, value: Any) -> Value:
    """A validated copy-free value for ``key``: Pose3 / Rot3 / 1-D float vector / float, all finite."""
    if isinstance(value, (gtsam.Pose3, gtsam.Rot3)):
        if not np.all(np.isfinite(value.matrix())):
            raise MeasurementError(f"{key_name(key)}: initial {type(value).__name__} contains NaN or inf")
        return value
    if isinstance(value, (float, int, np.floating, np.integer)) and not isinstance(value, bool):
        if not np.isfinite(value):
            raise MeasurementError(f"{key_name(key)}: initial value {value} is not finite")
        return float(value)
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise MeasurementError(f"{key_name(key)}: cannot use a {type(value).__name__} as a value; "
                               "give a gtsam.Pose3, gtsam.Rot3, a 1-D array or a float") from None
    if arr.ndim != 1 or arr.size == 0:
        raise MeasurementError(f"{key_name(key)}: a vector value must be 1-D and non-empty, got shape {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise MeasurementError(f"{key_name(key)}: initial vector contains NaN or inf at index {int(np.argmin(np.isfinite(arr)))}")
    return arr


def value_kind(value: Value) -> str:
    """The GTSAM type name of a checked value: ``Pose3``, ``Rot3``, ``Vector`` or ``Double``
    (``values.at<kind>``, ``isam.calculateEstimate<kind>``)."""
    if isinstance(value, gtsam.Pose3):
        return "Pose3"
    if isinstance(value, gtsam.Rot3):
        return "Rot3"
    return "Double" if isinstance(value, float) else "Vector"


def value_at(values: gtsam.Values, key: int, kind: str) -> Value:
    """``values.at<kind>(key)``."""
    return getattr(values, f"at{kind}")(key)


@dataclass(frozen=True)
class Step:
    """What arrives at one step: new factors, initial values of the variables they introduce,
    and (for the fixed-lag tracker) the time stamp of those variables in seconds."""

    factors: Sequence[Factor | gtsam.NonlinearFactor]
    values: Mapping[int, Any] = field(default_factory=dict)
    stamp: float | None = None

    def __post_init__(self):
        object.__setattr__(self, "factors", tuple(as_factor(f) for f in self.factors))
        object.__setattr__(self, "values", {int(k): check_value(int(k), v) for k, v in dict(self.values).items()})
        if self.stamp is not None and not (np.isfinite(self.stamp) and self.stamp >= 0):
            raise MeasurementError(f"stamp: must be a finite number of seconds ≥ 0, got {self.stamp!r}")


class Graph:
    """Factors + initial values + keys' meaning, for one estimation problem about ``model``.

    ``model`` is the :class:`manipgraph.objects.ObjectModel` the object-pose
    keys refer to (``None`` for problems without an object).
    """

    def __init__(self, model: Any = None):
        self.model = model
        self._factors: list[Factor] = []
        self._values = gtsam.Values()
        self._meanings: dict[int, str] = {}
        self._kinds: dict[int, str] = {}

    # ------------------------------------------------------------------ building
    def add(self, factor: Factor | gtsam.NonlinearFactor) -> int:
        """Add one factor; returns its index in the graph."""
        self._factors.append(as_factor(factor))
        return len(self._factors) - 1

    def insert(self, key: int, value: Any, meaning: str | None = None) -> None:
        """Initial value of a new variable (a key is inserted once; use :meth:`update` to change it)."""
        if self._values.exists(key):
            raise EstimationError(f"{key_name(key)} already has an initial value; use graph.update({key_name(key)}, …) to change it")
        value = check_value(key, value)
        self._values.insert(key, value)
        self._kinds[key] = value_kind(value)
        if meaning is not None:
            self.describe(key, meaning)

    def update(self, key: int, value: Any) -> None:
        """Replace the initial value of an inserted variable (same type)."""
        if not self._values.exists(key):
            raise EstimationError(f"{key_name(key)} has no initial value to update; insert it first")
        value = check_value(key, value)
        if value_kind(value) != self._kinds[key]:
            raise MeasurementError(f"{key_name(key)} holds a {self._kinds[key]}; cannot update it with a {value_kind(value)}")
        self._values.update(key, value)

    def add_step(self, step: Step) -> None:
        """Add a step's factors and insert its new values — all or nothing: a key that already has a
        value rejects the whole step before anything of it is stored."""
        taken = [key_name(k) for k in step.values if self._values.exists(k)]
        if taken:
            raise EstimationError(f"step inserts {', '.join(taken)}, which already have initial values; "
                                  "nothing of this step was added")
        for key, value in step.values.items():
            self.insert(key, value)
        for f in step.factors:
            self.add(f)

    def describe(self, key: int, meaning: str) -> None:
        """Say what ``key`` stands for (shown in reports)."""
        self._meanings[key] = str(meaning)

    # ------------------------------------------------------------------ queries
    def meaning(self, key: int) -> str:
        if key in self._meanings:
            return self._meanings[key]
        sym = gtsam.Symbol(key)
        template = _MEANINGS.get(chr(sym.chr()).lower())
        return template.format(i=sym.index()) if template else "variable"

    def kinds(self) -> dict[int, str]:
        """``{key: value kind}`` (see :func:`value_kind`)."""
        return dict(self._kinds)

    @property
    def factors(self) -> tuple[Factor, ...]:
        return tuple(self._factors)

    def keys(self) -> list[int]:
        return list(self._values.keys())

    def initial(self) -> gtsam.Values:
        """A copy of the initial values."""
        return gtsam.Values(self._values)

    def __len__(self) -> int:
        return len(self._factors)

    def validate(self, values: gtsam.Values | None = None) -> None:
        """Every factor's keys have a value and its error there is finite (else EstimationError)."""
        values = self._values if values is None else values
        for i, f in enumerate(self._factors):
            missing = [k for k in f.keys if not values.exists(k)]
            if missing:
                raise EstimationError(f"factor {i} ({f.family}) uses {key_name(missing[0])}, which has no initial value; "
                                      f"insert one with graph.insert(...) before solving")
            err = f.factor.error(values)
            if not np.isfinite(err):
                raise EstimationError(f"factor {i} ({f.family}) on {[key_name(k) for k in f.keys]} has a non-finite error "
                                      "at the initial values; a measurement holds NaN or inf — drop it")

    def factor_graph(self) -> gtsam.NonlinearFactorGraph:
        """The validated GTSAM graph (a fresh container sharing the factor objects)."""
        self.validate()
        return self._nonlinear()

    def linearize(self, values: gtsam.Values | None = None) -> gtsam.GaussianFactorGraph:
        """The whitened linear system at ``values`` (default: the initial values).

        At the true state this is the Fisher information of the scenario
        (``graph.linearize(truth).hessian()``), which the Cramér–Rao bound uses.
        """
        values = self._values if values is None else values
        self.validate(values)
        return self._nonlinear().linearize(values)

    def _nonlinear(self) -> gtsam.NonlinearFactorGraph:
        g = gtsam.NonlinearFactorGraph()
        for f in self._factors:
            g.add(f.factor)
        return g


def whitened_chi2(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> float:
    """``‖whitened error‖²`` (Gaussian part of a robust model); ``2·error`` for non-noise-model factors."""
    if hasattr(factor, "whitenedError"):
        e = np.asarray(factor.whitenedError(values), dtype=float)
        return float(e @ e)
    return 2.0 * float(factor.error(values))
