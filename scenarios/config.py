"""Scenario configuration: a strict pydantic base model and ``--set key=value`` overrides.

Every scenario's configuration is a :class:`ScenarioConfig` subclass: unknown
fields are rejected (``extra="forbid"``), values are validated by their type
and constraints, and the model is frozen, so a trial is fully described by
``(scenario, config, seed)``; infinities and NaN are rejected in every float
field (``allow_inf_nan=False``).  Overrides from the command line are dotted keys
(``errors.tof_sigma=0.002``) whose values are parsed as JSON where they can be
(numbers, booleans, lists) and taken as plain strings otherwise.  Every problem
becomes one :class:`~manipgraph.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from typing import Annotated, Any, TypeVar

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    ValidationError,
    ValidationInfo,
    field_validator,
)

from manipgraph.errors import ConfigError

C = TypeVar("C", bound="ScenarioConfig")


class ScenarioConfig(BaseModel):
    """Base of every scenario configuration: strict, frozen, JSON round-trippable."""

    model_config = ConfigDict(extra="forbid", frozen=True, validate_default=True, allow_inf_nan=False)


def _split_names(v: Any) -> Any:
    """``"a,b"`` (as typed after ``--set methods=``) → ``("a", "b")``; anything else unchanged."""
    return tuple(m.strip() for m in v.split(",")) if isinstance(v, str) else v


def _distinct_names(v: tuple[str, ...]) -> tuple[str, ...]:
    if len(set(v)) != len(v):
        raise ValueError(f"methods must be distinct, got {list(v)}")
    return v


def ordered(lo: str, hi: str) -> Any:
    """A validator of field ``hi`` requiring ``hi ≥ lo`` (declare ``lo`` first), for a range given by two fields:
    ``_range = ordered("min_turns", "max_turns")`` in the class body."""

    def check(cls, v: Any, info: ValidationInfo) -> Any:
        low = info.data.get(lo)  # absent when lo itself failed validation
        if low is not None and v < low:
            raise ValueError(f"{hi} ({v}) must be ≥ {lo} ({low})")
        return v

    return field_validator(hi)(check)


M = TypeVar("M")
#: The ``methods`` field of every scenario config: a comma-separated string or a list of distinct names.
MethodList = Annotated[tuple[M, ...], BeforeValidator(_split_names), AfterValidator(_distinct_names)]


def parse_overrides(items: Iterable[str]) -> dict[str, Any]:
    """``["a.b=1", "c=x"]`` → nested ``{"a": {"b": 1}, "c": "x"}``; a malformed item is a ConfigError."""
    nested: dict[str, Any] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip()
        if not sep or not key or any(not part for part in key.split(".")):
            raise ConfigError(f"--set {item!r}: expected KEY=VALUE (e.g. --set trials_turns=20)")
        try:
            value = json.loads(raw)
        except json.JSONDecodeError:
            value = raw
        node = nested
        parts = key.split(".")
        for part in parts[:-1]:
            child = node.setdefault(part, {})
            if not isinstance(child, dict):
                raise ConfigError(f"--set {key}: '{part}' is set both as a value and as a section")
            node = child
        node[parts[-1]] = value
    return nested


def build_config(config_cls: type[C], base: dict[str, Any] | None = None, overrides: Iterable[str] = ()) -> C:
    """Validate ``base`` (a plain dict of config values) with the ``--set`` overrides applied on top."""
    nested = parse_overrides(overrides)
    _refuse_booleans(config_cls, nested)
    data = _merge(dict(base or {}), nested)
    try:
        return config_cls.model_validate(data)
    except ValidationError as exc:
        err = exc.errors()[0]
        key = ".".join(str(p) for p in err["loc"]) or "<config>"
        if err["type"] == "extra_forbidden":
            raise ConfigError(f"unknown config key '{key}' for {config_cls.__name__}; "
                              f"known keys: {', '.join(known_keys(config_cls))}") from None
        raise ConfigError(f"config key '{key}': {err['msg']} (got {err.get('input')!r})") from None


def _refuse_booleans(config_cls: type[BaseModel], overrides: dict[str, Any], prefix: str = "") -> None:
    """``--set key=true`` on a numeric field is a ConfigError: pydantic would read ``true`` as 1 (or 1.0)."""
    for name, value in overrides.items():
        field = config_cls.model_fields.get(name)
        if field is None:
            continue  # an unknown key: model_validate names it with the known keys
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            if isinstance(value, dict):
                _refuse_booleans(sub, value, f"{prefix}{name}.")
        elif isinstance(value, bool) and sub in (int, float):
            kind = "an integer" if sub is int else "a number"
            raise ConfigError(f"config key '{prefix}{name}': expected {kind}, got {str(value).lower()} (a boolean); "
                              f"pass {kind}, e.g. --set {prefix}{name}={field.default!r}")


def known_keys(config_cls: type[BaseModel], prefix: str = "") -> list[str]:
    """Every settable dotted key of a configuration class."""
    keys = []
    for name, field in config_cls.model_fields.items():
        sub = field.annotation
        if isinstance(sub, type) and issubclass(sub, BaseModel):
            keys.extend(known_keys(sub, f"{prefix}{name}."))
        else:
            keys.append(f"{prefix}{name}")
    return keys


def config_digest(scenario: str, config: ScenarioConfig, seed: int) -> str:
    """A short stable hash of what makes trials comparable: scenario, every config value and the sweep seed."""
    payload = json.dumps({"scenario": scenario, "config": config.model_dump(mode="json"), "seed": int(seed)},
                         sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(payload.encode()).hexdigest()[:16]


def _merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    for key, value in update.items():
        if isinstance(value, dict) and isinstance(base.get(key), dict):
            base[key] = _merge(dict(base[key]), value)
        else:
            base[key] = value
    return base
