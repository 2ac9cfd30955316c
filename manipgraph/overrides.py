"""Dotted-key overrides of nested settings: ``--set a.b=1`` for a scenario configuration and for a rig file.

An item ``KEY=VALUE`` names a key by its dotted path; the value is parsed as JSON where it can be (numbers,
booleans, lists) and taken as a plain string otherwise (:func:`parse_overrides`); :func:`merge` applies the
nested result on top of a mapping, section by section.
"""

from __future__ import annotations

import json
from collections.abc import Iterable
from typing import Any

from manipgraph.errors import ConfigError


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


def merge(base: dict[str, Any], update: dict[str, Any]) -> dict[str, Any]:
    """``update`` applied on top of ``base``: nested mappings merged key by key, anything else replaced (a new
    dict; ``base`` is unchanged)."""
    out = dict(base)
    for key, value in update.items():
        out[key] = merge(out[key], value) if isinstance(value, dict) and isinstance(out.get(key), dict) else value
    return out
