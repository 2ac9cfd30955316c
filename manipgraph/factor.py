"""The factor type every layer shares: a GTSAM factor tagged with its catalogue family, and key checks.

It sits in the core (not in :mod:`manipgraph.factors`) because the graph
container, the front-ends and the estimators all hold factors without
depending on any one factor family.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from functools import cached_property

import gtsam
import numpy as np

from manipgraph.errors import FactorError


@dataclass(frozen=True)
class Factor:
    """A GTSAM factor tagged with its catalogue family (``"tactile_patch"``, ``"kinematic"``, …).

    ``reweights`` says that the factor down-weights its own large residuals inside its evaluation (a tactile
    patch's per-point IRLS weights), which a GTSAM robust noise model would otherwise be the only sign of.
    ``diagnose(values)``, where given, says why the factor's linearisation at ``values`` misrepresents what it
    observes (a contact resting on an edge of the model), with the remedy, else None: estimators' reports call
    it at the estimate."""

    family: str
    factor: gtsam.NonlinearFactor
    reweights: bool = False
    diagnose: Callable[[gtsam.Values], str | None] | None = field(default=None, compare=False)

    @cached_property
    def keys(self) -> tuple[int, ...]:
        return tuple(self.factor.keys())


def check_key(key, name: str, family: str) -> int:
    """A GTSAM key (an int in [0, 2⁶⁴), e.g. ``X(0)``) or a :class:`FactorError` naming the argument."""
    if isinstance(key, (bool, np.bool_)) or not isinstance(key, (int, np.integer)) or not 0 <= key < 2 ** 64:
        raise FactorError(f"{family}: {name} must be a GTSAM key (an int such as gtsam.symbol_shorthand.X(0)), "
                          f"got {key!r}")
    return int(key)
