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

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from manipgraph.errors import EstimationError, FactorError, ManipgraphError, MeasurementError
from manipgraph.factor import Factor
from manipgraph.validate import rotation_matrix

Value = gtsam.Pose3 | gtsam.Pose2 | gtsam.Rot3 | np.ndarray | float
_POSES = (gtsam.Pose3, gtsam.Pose2, gtsam.Rot3)
# The value kind a built-in GTSAM factor expects for all its keys, from its class name (``BetweenFactorPose2``).
_EXPECTS = re.compile(r"^(?:Prior|Between)Factor(Pose3|Pose2|Rot3|Double|Point3|Point2|Vector)$")
_STORED_AS = {"Point3": "Vector", "Point2": "Vector"}  # a point value is inserted as a vector (check_value)
_TYPE_MISMATCH = re.compile(r'Attempting to retrieve value with key "([^"]*)", type stored in Values is (\S+) '
                            r"but requested type was (\S+)")

# What the keys of docs/architecture.md "Conventions" stand for, by symbol character.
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
    """A family-tagged factor; a raw GTSAM factor gets the family ``"gtsam"``.

    A factor that names one variable twice (``BetweenFactorPose3(X(0), X(0), …)``) is refused: GTSAM
    accepts it and silently sums both Jacobian blocks into one column block."""
    if isinstance(factor, gtsam.NonlinearFactor):
        factor = Factor("gtsam", factor)
    if not isinstance(factor, Factor):
        raise FactorError(f"expected a manipgraph.factor.Factor or a gtsam.NonlinearFactor, "
                          f"got {type(factor).__name__}")
    keys = factor.keys
    if len(set(keys)) != len(keys):
        repeated = sorted({key_name(k) for k in keys if keys.count(k) > 1})
        raise FactorError(f"{factor.family} factor: variable {', '.join(repeated)} appears more than once among its "
                          f"keys {[key_name(k) for k in keys]}; a factor relates distinct variables")
    return factor


def check_key(key: Any, field: str = "key") -> int:
    """A GTSAM key: an integer in [0, 2⁶⁴) (``X(3)``, ``gtsam.symbol("b", 0)``); anything else is refused here
    rather than by pybind's overload resolution."""
    if isinstance(key, bool) or not isinstance(key, (int, np.integer)):
        raise EstimationError(f"{field}: a key must be an int such as X(3), got {type(key).__name__} {key!r}")
    if not 0 <= int(key) < 2 ** 64:
        raise EstimationError(f"{field}: key {int(key)} is outside [0, 2**64); build keys with gtsam.symbol / X(i)")
    return int(key)


def check_value(key: int, value: Any) -> Value:
    """A validated copy-free value for ``key``: Pose3 / Pose2 / Rot3 (a proper rotation) / 1-D float vector /
    float, all finite.  GTSAM keeps a Pose3 or Rot3 built from a matrix as given: a rotation that is not
    orthonormal would scale every point the pose maps."""
    if isinstance(value, _POSES):
        M = np.asarray(value.matrix())
        if not np.all(np.isfinite(M)):
            raise MeasurementError(f"{key_name(key)}: initial {type(value).__name__} contains NaN or inf")
        if not isinstance(value, gtsam.Pose2):
            rotation_matrix(M[:3, :3], f"{key_name(key)}: initial {type(value).__name__}")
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
        bad = int(np.argmin(np.isfinite(arr)))
        raise MeasurementError(f"{key_name(key)}: initial vector contains NaN or inf at index {bad}")
    return arr


def value_kind(value: Value) -> str:
    """The GTSAM type name of a checked value: ``Pose3``, ``Pose2``, ``Rot3``, ``Vector`` or ``Double``
    (``values.at<kind>``, ``isam.calculateEstimate<kind>``)."""
    for cls in _POSES:
        if isinstance(value, cls):
            return cls.__name__
    return "Double" if isinstance(value, float) else "Vector"


def type_disagreement(factor: Factor, kinds: Mapping[int, str]) -> str | None:
    """Why ``factor`` cannot be evaluated on values of ``kinds`` (a ``BetweenFactorPose2`` on a Pose3), else
    None.  Built-in prior/between factors are checked from their class; any other factor's disagreement shows
    as GTSAM's "Attempting to retrieve value" when it is evaluated, which :func:`evaluation_failure` words."""
    m = _EXPECTS.match(type(factor.factor).__name__)
    if m is None:
        return None
    for k in factor.keys:
        if k in kinds and kinds[k] != _STORED_AS.get(m.group(1), m.group(1)):
            return (f"{key_name(k)} holds a {kinds[k]} but this {type(factor.factor).__name__} expects a {m.group(1)}; "
                    f"use the factor of the value's type")
    return None


def evaluation_failure(factor: Factor, values: gtsam.Values) -> str | None:
    """Why ``factor`` cannot be evaluated at ``values`` — it raises (a user factor's callback, a value of another
    type than the factor reads) or its error is non-finite — else None.  Any exception of the factor is caught:
    a user factor may raise anything, and it must become a reason, not escape an estimator."""
    try:
        err = factor.factor.error(values)
    except Exception as exc:  # noqa: BLE001 — a user factor's exception of any type is a verdict on the factor
        return describe_failure(exc)
    if not np.isfinite(err):
        return "non-finite error at the linearisation point (a measurement holds NaN or inf)"
    return None


def describe_failure(exc: BaseException) -> str:
    """A factor's exception as a reason; GTSAM's type-mismatch message is reworded with the key's name."""
    text = str(exc).strip()
    m = _TYPE_MISMATCH.search(text)
    if m is not None:
        key = m.group(1)
        stored = re.sub(r".*<gtsam::(\w+)>.*", r"\1", m.group(2))
        wanted = m.group(3).replace("gtsam::", "")
        return f"{key} holds a {stored} but the factor reads it as a {wanted}; use the factor of the value's type"
    first = text.splitlines()[0] if text else type(exc).__name__
    return f"evaluation failed: {first}" if isinstance(exc, ManipgraphError) else \
        f"evaluation failed: {type(exc).__name__}: {first}"


def measurement_failure(factor: Factor) -> str | None:
    """Why a built-in GTSAM factor's own measurement or noise model cannot be used (NaN or inf in its ``prior()``
    / ``measured()``, or in its noise model's σ), else None; it is judged without any values."""
    raw = factor.factor
    for name in ("prior", "measured"):
        get = getattr(raw, name, None)
        if callable(get) and not isinstance(raw, gtsam.CustomFactor):
            m = get()
            m = m.matrix() if hasattr(m, "matrix") else m
            if not np.all(np.isfinite(np.asarray(m, dtype=float))):
                return f"its {name}() measurement holds NaN or inf; drop the invalid sample before building the factor"
    noise = getattr(raw, "noiseModel", lambda: None)()
    if isinstance(noise, gtsam.noiseModel.Robust):
        noise = noise.noise()
    if isinstance(noise, gtsam.noiseModel.Gaussian) and not np.all(np.isfinite(noise.R())):
        return "its noise model holds NaN or inf; build it from finite σ"
    return None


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
        if not isinstance(self.values, Mapping):
            raise EstimationError("Step.values: expected a mapping key → initial value, "
                                  f"got {type(self.values).__name__}")
        object.__setattr__(self, "values", {check_key(k, "Step.values"): check_value(int(k), v)
                                            for k, v in dict(self.values).items()})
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
        self._waiting: dict[int, list[int]] = {}  # key without a value yet → factors added by hand that use it

    # ------------------------------------------------------------------ building
    def add(self, factor: Factor | gtsam.NonlinearFactor) -> int:
        """Add one factor; returns its index in the graph.

        A factor added by hand is judged at once, before any estimator sees it: its own measurement
        (:func:`measurement_failure`), the types of the values its keys already hold
        (:func:`type_disagreement`), and — as soon as every key it uses has an initial value, here or at the
        :meth:`insert` that completes it — its evaluation there (:func:`evaluation_failure`).  A refused factor
        is not added."""
        f = as_factor(factor)
        index = len(self._factors)
        reason = measurement_failure(f) or type_disagreement(f, self._kinds)
        missing = [k for k in f.keys if not self._values.exists(k)]
        if reason is None and not missing:
            reason = evaluation_failure(f, self._values)
        if reason is not None:
            raise FactorError(f"factor {index} ({f.family}) on {[key_name(k) for k in f.keys]}: {reason}"
                              + (" at the initial values" if reason.startswith("non-finite") else ""))
        self._factors.append(f)
        if missing:
            self._waiting.setdefault(missing[0], []).append(index)
        return index

    def insert(self, key: int, value: Any, meaning: str | None = None) -> None:
        """Initial value of a new variable (a key is inserted once; use :meth:`update` to change it).

        Every factor added by hand that this value completes is evaluated here (see :meth:`add`); if one
        cannot be, the value is not inserted and the error names the factor."""
        key = check_key(key)
        if self._values.exists(key):
            raise EstimationError(f"{key_name(key)} already has an initial value; "
                                  f"use graph.update({key_name(key)}, …) to change it")
        value = check_value(key, value)
        self._values.insert(key, value)
        self._kinds[key] = value_kind(value)
        try:
            self._judge_waiting(key)
        except FactorError:
            self._values.erase(key)
            del self._kinds[key]
            raise
        if meaning is not None:
            self.describe(key, meaning)

    def _judge_waiting(self, key: int) -> None:
        """Evaluate the hand-added factors that waited for ``key``; a factor still missing a key waits for it."""
        waiting = self._waiting.pop(key, [])
        moved: dict[int, list[int]] = {}
        for i in waiting:
            f = self._factors[i]
            missing = [k for k in f.keys if not self._values.exists(k)]
            if missing:
                moved.setdefault(missing[0], []).append(i)
                continue
            reason = type_disagreement(f, self._kinds) or evaluation_failure(f, self._values)
            if reason is not None:
                self._waiting[key] = waiting
                raise FactorError(f"factor {i} ({f.family}) on {[key_name(k) for k in f.keys]}: {reason} "
                                  f"(judged at graph.insert({key_name(key)}, …); nothing was inserted)")
        for k, ids in moved.items():
            self._waiting.setdefault(k, []).extend(ids)

    def update(self, key: int, value: Any) -> None:
        """Replace the initial value of an inserted variable (same type)."""
        key = check_key(key)
        if not self._values.exists(key):
            raise EstimationError(f"{key_name(key)} has no initial value to update; insert it first")
        value = check_value(key, value)
        if value_kind(value) != self._kinds[key]:
            raise MeasurementError(f"{key_name(key)} holds a {self._kinds[key]}; "
                                   f"cannot update it with a {value_kind(value)}")
        self._values.update(key, value)

    def add_step(self, step: Step) -> None:
        """Add a step's factors and insert its new values — all or nothing: a key that already has a
        value rejects the whole step before anything of it is stored."""
        taken = [key_name(k) for k in step.values if self._values.exists(k)]
        if taken:
            raise EstimationError(f"step inserts {', '.join(taken)}, which already have initial values; "
                                  "nothing of this step was added")
        for key, value in step.values.items():  # a step's factors follow the estimators' bad-factor policy
            self._values.insert(key, value)
            self._kinds[key] = value_kind(value)
        self._factors.extend(step.factors)

    def without_values(self) -> list[tuple[int, int]]:
        """``(factor index, key)`` of every factor added by hand that uses a key still without an initial value."""
        return sorted((i, k) for k, ids in self._waiting.items() for i in ids)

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

    def problems(self, values: gtsam.Values | None = None) -> list[tuple[int, str]]:
        """``(factor index, reason)`` of every factor that cannot be evaluated at ``values`` (default: the
        initial values): a key without a value, a value of another type than the factor expects, an exception,
        a non-finite error (:func:`type_disagreement`, :func:`evaluation_failure`)."""
        values = self._values if values is None else values
        out = []
        for i, f in enumerate(self._factors):
            missing = [k for k in f.keys if not values.exists(k)]
            reason = (f"uses {key_name(missing[0])}, which has no initial value; insert one with graph.insert(...)"
                      if missing else type_disagreement(f, self._kinds) or evaluation_failure(f, values))
            if reason is not None:
                out.append((i, reason))
        return out

    def validate(self, values: gtsam.Values | None = None) -> None:
        """Every factor can be evaluated at ``values`` (see :meth:`problems`), else EstimationError."""
        for i, reason in self.problems(values)[:1]:
            f = self._factors[i]
            raise EstimationError(f"factor {i} ({f.family}) on {[key_name(k) for k in f.keys]}: {reason}")

    def error(self, values: gtsam.Values | None = None) -> float:
        """The graph's own objective ``½ Σ ‖whitened error‖²`` (robust losses applied) at ``values`` (default: the
        initial values) — what GTSAM's optimisers minimise, without anything an estimator adds."""
        values = self._values if values is None else values
        self.validate(values)
        return float(self._nonlinear().error(values))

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


def whitened_residual(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> np.ndarray | None:
    """The residual at ``values`` whitened by the Gaussian part of the factor's noise model (GTSAM's own
    ``whitenedError`` also applies a robust weight, which would hide the outlier a χ² is meant to show); None
    for a factor without a noise model."""
    if not hasattr(factor, "unwhitenedError"):
        return None
    noise = factor.noiseModel()
    if isinstance(noise, gtsam.noiseModel.Robust):
        noise = noise.noise()
    return np.asarray(noise.whiten(np.asarray(factor.unwhitenedError(values), dtype=float)), dtype=float)


def whitened_chi2(factor: gtsam.NonlinearFactor, values: gtsam.Values) -> float:
    """``‖whitened error‖²`` at ``values`` (:func:`whitened_residual`); ``2·error`` for a factor without a noise
    model."""
    e = whitened_residual(factor, values)
    return 2.0 * float(factor.error(values)) if e is None else float(e @ e)
