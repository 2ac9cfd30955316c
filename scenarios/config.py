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
from functools import cache
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any, Literal, TypeVar

from pydantic import (
    AfterValidator,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Field,
    ValidationError,
    ValidationInfo,
    field_validator,
    model_validator,
)

from manipgraph.errors import ConfigError, ModelError
from manipgraph.overrides import merge, parse_overrides

if TYPE_CHECKING:
    from manipgraph.objects import ObjectModel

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


_MESH_SUFFIXES = (".obj", ".stl", ".ply", ".off", ".glb", ".gltf", ".dae")
_SYMMETRIES = Literal["none", "cube", "cylinder_z", "cylinder_z_flip"]


class ObjectSpec(ScenarioConfig):
    """The manipulated object of a scenario: a built-in catalogue ``name`` or a mesh / URDF ``path``.

    On the command line ``--set object=duck`` names a catalogue object and ``--set object=/p/thing.urdf``
    a URDF (its coordinates are metres by definition); a mesh file needs its ``units``:
    ``--set object.path=/p/thing.obj --set object.units=mm --set object.scale=[1,1,2]``.
    """

    name: str | None = Field(None, description="a built-in object (manipgraph.objects.names())")
    path: str | None = Field(None, description="a mesh file (.obj, .stl, .ply, …) or a single-link .urdf")
    units: Literal["m", "cm", "mm"] | None = Field(None, description=(
        "unit of a mesh file's coordinates (required for a mesh; a URDF is metres)"))
    scale: float | tuple[float, float, float] = Field(1.0, description=(
        "factor, or (sx, sy, sz), applied after the unit conversion (a URDF's <mesh scale> is applied too)"))
    repair: bool = Field(False, description="close holes of a mesh that is not watertight (objects.from_mesh)")
    resolution: float | None = Field(None, gt=0, le=0.02, description="m: SDF grid spacing (default 1 mm)")
    symmetry: _SYMMETRIES | None = Field(None, description=(
        "declared symmetry of a mesh/URDF object: none, cube (24 rotations), cylinder_z (continuous about z), "
        "cylinder_z_flip (and the 180° flip); a catalogue object's own symmetry is used"))

    @model_validator(mode="before")
    @classmethod
    def _from_string(cls, v: Any) -> Any:
        if not isinstance(v, str):
            return v
        if v.lower().endswith((".urdf", *_MESH_SUFFIXES)):
            return {"path": v}
        return {"name": v}

    @model_validator(mode="after")
    def _one_source(self) -> ObjectSpec:
        if (self.name is None) == (self.path is None):
            raise ValueError("give exactly one of object.name (a catalogue object) and object.path (a mesh or URDF)")
        if self.name is not None:
            from manipgraph import objects

            if self.name not in objects.names():
                raise ValueError(f"unknown object {self.name!r}; built-in objects are {', '.join(objects.names())} "
                                 "(or give object.path, a mesh or URDF file)")
            extra = [k for k in ("units", "resolution", "symmetry") if getattr(self, k) is not None]
            if extra or self.scale != 1.0 or self.repair:
                raise ValueError(f"object.name={self.name!r} is a catalogue object; "
                                 f"{', '.join(extra) or 'scale/repair'} apply only to object.path")
        elif self.path.lower().endswith(".urdf"):
            if self.units not in (None, "m") or self.scale != 1.0:
                raise ValueError("a URDF's coordinates are metres and its <mesh scale> is applied: "
                                 "leave object.units and object.scale unset")
        elif self.units is None:
            raise ValueError(f"object.units is required for the mesh {self.path!r} ('m', 'cm' or 'mm')")
        return self

    def load(self) -> ObjectModel:
        """The object model (built once per process and spec); a load failure is a :class:`ConfigError`."""
        return _load_object(self)


@cache
def _load_object(spec: ObjectSpec) -> ObjectModel:
    from manipgraph import objects

    try:
        if spec.name is not None:
            return objects.get(spec.name)
        symmetry = {None: None, "none": None, "cube": objects.Symmetry.cube(),
                    "cylinder_z": objects.Symmetry.cylinder(flip=False),
                    "cylinder_z_flip": objects.Symmetry.cylinder()}[spec.symmetry]
        path = Path(spec.path).expanduser()
        if path.suffix.lower() == ".urdf":
            return objects.from_urdf(path, repair=spec.repair, symmetry=symmetry, resolution=spec.resolution)
        return objects.from_mesh(path, units=spec.units, scale=spec.scale, repair=spec.repair, symmetry=symmetry,
                                 resolution=spec.resolution)
    except ModelError as exc:
        raise ConfigError(f"config key 'object': {exc}") from None


M = TypeVar("M")
#: The ``methods`` field of every scenario config: a comma-separated string or a list of distinct names.
MethodList = Annotated[tuple[M, ...], BeforeValidator(_split_names), AfterValidator(_distinct_names)]


def build_config(config_cls: type[C], base: dict[str, Any] | None = None, overrides: Iterable[str] = ()) -> C:
    """Validate ``base`` (a plain dict of config values) with the ``--set`` overrides applied on top."""
    nested = parse_overrides(overrides)
    _refuse_booleans(config_cls, nested)
    data = merge(dict(base or {}), nested)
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
