"""Simulated time-of-flight proximity beams (the VL6180x of the pre-touch Rubik's cube thesis).

Beams are cast against ``model.mesh`` through :class:`~manipgraph.sim.raycast.Raycaster`
and come back as :class:`~manipgraph.records.ProximityBeams`; a beam with no
return marks free space up to the target colour's detection range.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Literal

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from manipgraph.errors import MeasurementError
from manipgraph.records import ProximityBeams
from manipgraph.sim.raycast import Raycaster

Colour = Literal["white", "grey", "black"]


@dataclass(frozen=True)
class TofSensor:
    """VL6180x ToF range model (pre-touch Rubik's cube thesis §2).

    ``sigma`` (1 mm) holds inside the specified ``spec_range`` (1–10 cm);
    outside it the noise is ``sigma_outside`` (an assumption: the thesis's
    Fig. 2.2 boxplots widen there).  ``detection_range`` is the farthest return
    per target colour: 25.5 cm for light targets (thesis), 10 cm for black
    (no return beyond the specification), grey in between (assumption).
    """

    sigma: float = 1e-3
    sigma_outside: float = 3e-3
    spec_range: tuple[float, float] = (0.01, 0.10)
    detection_range: dict = field(default_factory=lambda: {"white": 0.255, "grey": 0.18, "black": 0.10})

    def expected(self, raycaster: Raycaster, S_T_O: gtsam.Pose3, origin_S: ArrayLike, direction_S: ArrayLike, *,
                 colour: Colour = "white", stamp: float = 0.0, sensor: str = "tof") -> ProximityBeams:
        """The noise-free readings of beams from ``origin_S`` along unit ``direction_S`` with the model at
        ``S_T_O``: what an estimator predicts a scan will return (the record's ``sigma`` as :meth:`simulate`)."""
        beams, _ = self._cast(raycaster, S_T_O, origin_S, direction_S, colour, stamp, sensor)
        return beams

    def simulate(self, raycaster: Raycaster, S_T_O: gtsam.Pose3, origin_S: ArrayLike, direction_S: ArrayLike,
                 rng: np.random.Generator, *, colour: Colour = "white", stamp: float = 0.0,
                 sensor: str = "tof") -> ProximityBeams:
        """Readings of beams from ``origin_S`` along unit ``direction_S`` with the model at ``S_T_O``.

        The record's ``sigma`` is the largest noise used by a returned beam
        (``sigma`` when all hits lie inside the specified range).
        """
        beams, sig = self._cast(raycaster, S_T_O, origin_S, direction_S, colour, stamp, sensor)
        returned = beams.returned
        reading = beams.range.copy()
        reading[returned] = np.clip(reading[returned] + rng.normal(0.0, 1.0, int(returned.sum())) * sig[returned],
                                    0.0, beams.max_range)
        return dataclasses.replace(beams, range=reading)

    def _cast(self, raycaster: Raycaster, S_T_O: gtsam.Pose3, origin_S: ArrayLike, direction_S: ArrayLike,
              colour: Colour, stamp: float, sensor: str) -> tuple[ProximityBeams, np.ndarray]:
        """Noise-free readings and each beam's noise σ (inside or outside the specified range)."""
        if colour not in self.detection_range:
            raise MeasurementError(f"colour must be one of {sorted(self.detection_range)}, got {colour!r}")
        max_range = float(self.detection_range[colour])
        t, hit, _ = raycaster.cast(S_T_O, origin_S, direction_S)
        returned = hit & (t <= max_range)
        lo, hi = self.spec_range
        sig = np.where((t >= lo) & (t <= hi), self.sigma, self.sigma_outside)
        reading = np.where(returned, t, max_range)
        record_sigma = float(sig[returned].max()) if returned.any() else self.sigma
        return ProximityBeams(origin_S=origin_S, direction_S=direction_S, range=reading, sigma=record_sigma,
                              max_range=max_range, returned=returned, sensor=sensor, stamp=stamp), sig
