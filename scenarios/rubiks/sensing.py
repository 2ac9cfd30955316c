"""What the Rubik's-cube cell senses of the true world: joint encoders and the fingertip ToF sweep.

Every reading is drawn from the trial's stream for its event, so every method
sees the same noise and the same sensor faults (a missed edge, spurious returns).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from manipgraph.records import ProximityBeams
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks.control import beam_geometry, cell_arm, scan_mount, sweep_beams, sweep_fingers
from manipgraph.scenarios.rubiks.frames import cube_model
from manipgraph.scenarios.rubiks.fsm import Arm
from manipgraph.scenarios.rubiks.world import World
from manipgraph.sim.tof import TofSensor


@dataclass(frozen=True)
class Sweep:
    """One closing sweep: ToF beams in the scanning gripper's frame G (from its *read* finger angles)."""

    arm: Arm
    q_arm_read: np.ndarray  # the scanning arm's joint reading
    beams: ProximityBeams


def _float32(metres):
    """Ranges as a ToF driver publishes them: float32 (``sensor_msgs/Range``), so a recording of the trial
    carries the very readings the trial used."""
    return np.asarray(metres, dtype=np.float32).astype(float)


def read(world: World, q: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Encoder reading of joint values ``q``."""
    return np.asarray(q, dtype=float) + rng.normal(0.0, world.err.encoder_sigma, np.shape(q)) \
        if world.err.encoder_sigma > 0 else np.array(q, dtype=float)


def tof_sensor(err) -> TofSensor:
    """The fingertip ToF module's range model under the trial's error model ``err``."""
    return TofSensor(sigma=err.tof_sigma, sigma_outside=3.0 * err.tof_sigma)


def sweep(world: World, arm: Arm, q_arm: np.ndarray, rng: np.random.Generator) -> Sweep:
    """The closing sweep of ``arm``'s fingertip ToF module at arm joints ``q_arm`` (thesis ch. 3.4)."""
    cfg, err = world.config.scan, world.err
    tof_rng, fault_rng, read_rng = rng.spawn(3)  # separate streams: every method sees the same faults
    ca = cell_arm(arm)
    mount = scan_mount(ca, cfg.mount)
    lower, upper = ca.gripper.lower[0], ca.gripper.upper[0]
    finger = sweep_fingers(arm, cfg.readings)
    finger_read = np.clip(read(world, finger, read_rng), lower, upper)
    o_true, d_true = sweep_beams(arm, cfg.mount, cfg.readings)
    o_read, d_read = beam_geometry(ca, mount, finger_read)
    G_T_O = world.W_T_G(arm, q_arm).between(world.W_T_O())
    sim = tof_sensor(err).simulate(harness.raycaster(cube_model()), G_T_O, o_true, d_true, tof_rng, colour="black")
    rng_m, returned = sim.range.copy(), sim.returned.copy()
    if fault_rng.random() < err.missed_edge_rate and returned.any():
        first = int(np.argmax(returned))
        lost = slice(first, first + err.missed_edge_readings)
        returned[lost], rng_m[lost] = False, sim.max_range
    spurious = fault_rng.random(cfg.readings) < err.spurious_rate
    spurious_range = fault_rng.uniform(0.0, sim.max_range, cfg.readings)
    rng_m[spurious] = spurious_range[spurious]
    returned[spurious] = True
    beams = ProximityBeams(origin_S=o_read, direction_S=d_read, range=_float32(rng_m), sigma=err.tof_sigma,
                           max_range=float(_float32(sim.max_range)), returned=returned, sensor=cfg.mount)
    return Sweep(arm, read(world, q_arm, read_rng), beams)
