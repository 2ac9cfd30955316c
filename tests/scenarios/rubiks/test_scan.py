"""The thesis's pre-regrasp scan: the closing sweep finds the cube edge where the cube is; the gate."""

import gtsam
import numpy as np
import pytest

from manipgraph import se3
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks import control, frames, sensing
from manipgraph.scenarios.rubiks import world as w
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.methods import Baseline, PretouchReset, detect_edge, gate_beams

QUIET = dict(calibration_sigma=0, calibration_sigma_rot=0, regrasp_sigma=0, turn_slip_sigma=0, pickup_sigma=0,
             encoder_sigma=0, regrasp_sigma_rot=0, pinch_sigma=0, spurious_rate=0, missed_edge_rate=0,
             tof_sigma=1e-4)


def _scan(config, offset_xz, holder="left", gp=0, seed=0):
    """Hold the cube offset by ``offset_xz`` (m) from its nominal grasp, scan it from the nominal scan pose."""
    world = w.World(config, harness.Trial(config, seed))
    world.pickup(holder, gp, np.random.default_rng(0))
    t = se3.translation(world.H_T_O) + np.array([offset_xz[0], 0.0, offset_xz[1]])
    world.H_T_O = gtsam.Pose3(world.H_T_O.rotation(), t)
    free = "right" if holder == "left" else "left"
    q = control.nominal_q(free, holder, gp, ("scan", 0.0), config.scan.mount, config.scan.standoff)
    sweep = sensing.sweep(world, free, q, np.random.default_rng(seed))
    H_T_S = world.W_T_G(holder, control.holding_q(holder)).compose(frames.G_T_H).between(world.W_T_G(free, q))
    return world, sweep, H_T_S


@pytest.mark.parametrize("holder, gp", [("left", 0), ("right", 2)])
@pytest.mark.parametrize("offset_mm", [(0.0, 0.0), (4.0, -5.0), (-6.0, 7.0)])
def test_edge_and_final_reading_find_the_cube(holder, gp, offset_mm):
    config = RubiksConfig(errors=QUIET)
    world, sweep, H_T_S = _scan(config, np.array(offset_mm) * 1e-3, holder, gp)
    beams = sweep.beams
    assert not beams.returned[0] and beams.returned[-1], "the sweep starts beside the cube and ends over it"
    found = detect_edge(beams, H_T_S, config.scan.edge_threshold)
    x_true, _, z_true = se3.translation(world.H_T_O)
    spacing = np.max(np.abs(np.diff(se3.transform_points(H_T_S, beams.origin_S)[:, 2])))
    assert found.x_face - frames.HALF == pytest.approx(x_true, abs=1e-3)
    # The first changed reading lies on the face, at most one reading past the edge.
    assert 0.0 <= z_true - (found.z_edge - frames.HALF) <= spacing + 1e-3


def test_pretouch_reset_recovers_a_shifted_grasp_that_the_baseline_misses():
    config = RubiksConfig(errors=QUIET)
    world, sweep, _ = _scan(config, (5e-3, -6e-3))
    base, pre = Baseline(config), PretouchReset(config)
    for m in (base, pre):
        m.start("left", frames.O_T_H_hold("left", 0))
        m.at_home(1, control.holding_q("left"))
    pre.scan(1, sweep)
    err = lambda m: se3.translation(m.H_T_O())[[0, 2]] - se3.translation(world.H_T_O)[[0, 2]]
    assert np.allclose(err(base), [-5e-3, 6e-3], atol=1e-6)
    assert np.all(np.abs(err(pre)) < 3e-3)


def test_gate_drops_a_spurious_reading_and_keeps_the_consistent_ones():
    config = RubiksConfig(errors=QUIET)
    world, sweep, _ = _scan(config, (0.0, 0.0))
    beams = sweep.beams
    q = control.nominal_q("right", "left", 0, ("scan", 0.0), config.scan.mount, config.scan.standoff)
    S_T_O = world.W_T_G("right", q).between(world.W_T_O())
    clean = gate_beams(beams, S_T_O, config)
    assert clean.returned.sum() == beams.returned.sum()  # every true hit passes the gate
    assert clean.returned.sum() < len(clean.range) < len(beams.range)  # free beams only near the cube
    bad_range = beams.range.copy()
    bad_range[2] = 0.005  # a return in mid-air, 25 mm before the face
    returned = beams.returned.copy()
    returned[2] = True
    from manipgraph.records import ProximityBeams
    spurious = ProximityBeams(origin_S=beams.origin_S, direction_S=beams.direction_S, range=bad_range,
                              sigma=beams.sigma, max_range=beams.max_range, returned=returned)
    kept = gate_beams(spurious, S_T_O, config)
    assert len(kept.range) == len(clean.range) and 0.005 not in kept.range
