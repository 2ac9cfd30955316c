"""graph.scan="info": the rubiks tracker scans when the next grasp's predicted miss risk asks for it, where the
predicted sweep observes most (pre-touch Rubik's cube thesis ch. 3.4 scans before every regrasp)."""

import numpy as np
import pytest
from gtsam.symbol_shorthand import B
from scipy.special import erfc

from manipgraph import se3
from manipgraph.records import ProximityBeams
from manipgraph.scenarios import harness
from manipgraph.scenarios.rubiks import fsm, methods
from manipgraph.scenarios.rubiks.config import RubiksConfig
from manipgraph.scenarios.rubiks.control import cell_arm, command, nominal_q, sweep_beams, target_frame
from manipgraph.scenarios.rubiks.cube import face_sequence
from manipgraph.scenarios.rubiks.frames import O_T_H_hold, O_T_H_turn, cube_model, spec_key, xz_offset
from manipgraph.scenarios.rubiks.scenario import _SEQUENCE, simulate
from manipgraph.scenarios.rubiks.sensing import Sweep, tof_sensor


@pytest.mark.parametrize("seed", range(4))
def test_offset_map_is_the_derivative_of_the_grasp_offset(seed):
    """The grasp lands at B·B̂⁻¹·Ô·O_T_H; the cube is at O = Ô·Exp(ξ_O), the base at B̂·Exp(ξ_B): the offset the
    world measures (frames.xz_offset) moves by offset_map · [ξ_O; ξ_B] to first order."""
    rng = np.random.default_rng(seed)
    O_hat = se3.expmap(rng.normal(0, [0.3] * 3 + [0.2] * 3))
    B_hat = se3.expmap(rng.normal(0, [0.3] * 3 + [0.5] * 3))
    O_T_H = O_T_H_turn("R", "left") if seed % 2 else O_T_H_hold("right", 1)
    L = methods.offset_map(O_hat, B_hat, O_T_H)
    xi = rng.normal(0, 1e-6, 12)
    W_T_O, B_true = O_hat.compose(se3.expmap(xi[:6])), B_hat.compose(se3.expmap(xi[6:]))
    W_T_H = B_true.compose(B_hat.inverse()).compose(O_hat).compose(O_T_H)
    moved = xz_offset(W_T_H.between(W_T_O), O_T_H)
    assert np.allclose(moved, L @ xi, rtol=1e-4, atol=1e-12)
    assert np.allclose(xz_offset(O_T_H.inverse(), O_T_H), 0.0, atol=1e-15)


def test_grasp_miss_risk_adds_the_execution_error():
    config = RubiksConfig()
    s, tol = config.errors.regrasp_sigma, config.tolerance
    assert methods.grasp_miss_risk(np.zeros((2, 2)), config) == pytest.approx(2 * erfc(tol / (s * np.sqrt(2))))
    est = np.diag([2e-3, 0.5e-3]) ** 2
    expected = sum(erfc(tol / (np.sqrt(v + s ** 2) * np.sqrt(2))) for v in np.diag(est))
    assert methods.grasp_miss_risk(est, config) == pytest.approx(expected, rel=1e-12)


def _run(config: RubiksConfig, seed: int = 3):
    trial = harness.Trial(config, seed)
    _, moves = face_sequence(trial.rng(0, _SEQUENCE), solver=config.solver, min_turns=config.min_turns,
                             max_turns=config.max_turns)
    tracker = methods.GraphTracker(config)
    record, _ = simulate(trial, moves, tracker)
    return tracker, record


SHORT = dict(methods=("graph_online",), min_turns=3, max_turns=3)


def test_info_scans_only_while_the_next_grasp_is_at_risk():
    """Under the default error model every regrasp's miss risk without a sweep is above 1e-4 (a turn's slip or
    a handover's execution error, ~2 mm, is only seen by a sweep), so info sweeps at least once per regrasp;
    with the error sources made small the estimate alone is safe and info makes no sweep at all, where the
    thesis's procedure still sweeps before every regrasp."""
    _, default = _run(RubiksConfig(**SHORT, graph={"scan": "info"}))
    assert default["solved"] and default["events"] <= default["scans"] <= 3 * default["events"]
    small = {"regrasp_sigma": 2e-4, "turn_slip_sigma": 2e-4, "pickup_sigma": 2e-4, "calibration_sigma": 1e-4,
             "calibration_sigma_rot": 1e-4}
    _, info = _run(RubiksConfig(**SHORT, graph={"scan": "info"}, errors=small))
    _, every = _run(RubiksConfig(**SHORT, errors=small))
    assert info["solved"] and info["scans"] == 0
    assert every["scans"] == every["events"] > 0


def test_a_sweep_that_crosses_the_edge_observes_the_edge_direction():
    """The predicted sweep (cubature over the joint marginal) shrinks the holder-frame z of the cube relative
    to the scanning arm only when its beams cross the +z_H edge: the centred sweep does, one moved 20 mm past
    the edge does not (and it learns less of x too: fewer of its beams return)."""
    tracker, _ = _run(RubiksConfig(**SHORT, graph={"scan": "info", "scan_shifts": (-0.006, -0.003, 0.0, 0.003, 0.006)}))
    core = tracker.core  # the shared grasp tracker (manipgraph.tracking.grasps)
    free = fsm.other(core.holder)
    b = B(methods.ARM_INDEX[free])
    S = core.joint_covariance([core.x, b])
    L = methods.offset_map(core.W_T_O(), core.value(b), tracker.H_T_O().inverse())
    prior = np.sqrt(np.diag(L @ S @ L.T))
    centred = np.sqrt(np.diag(L @ tracker._after_scan(free, 0.0, S) @ L.T))
    past = np.sqrt(np.diag(L @ tracker._after_scan(free, 0.02, S) @ L.T))
    assert centred[1] < 0.5 * prior[1] and past[1] > 0.8 * prior[1], (prior, centred, past)
    assert centred[0] < 0.8 * prior[0] and centred[0] < past[0], (prior, centred, past)


def _sweep_at_estimate(tracker, rng):
    """A fault-free sweep as the tracker's own estimate predicts it (the scan the next regrasp asks for, ToF
    noise drawn from ``rng``)."""
    config, core = tracker.config, tracker.core
    sc = config.scan
    holder, free = core.holder, fsm.other(core.holder)
    key = spec_key(None)
    q = command(free, tracker.W_T_O().compose(target_frame(key, holder, free, sc.mount, sc.standoff)),
                tracker.W_T_B(free), nominal_q(free, holder, 0, key, sc.mount, sc.standoff))
    o, d = sweep_beams(free, sc.mount, sc.readings)
    G_T_O = tracker.W_T_B(free).compose(cell_arm(free).arm.fk(q)).between(tracker.W_T_O())
    clean = tof_sensor(config.errors).expected(harness.raycaster(cube_model()), G_T_O, o, d, colour="black")
    noise = np.where(clean.returned, rng.normal(0.0, config.errors.tof_sigma, len(o)), 0.0)
    return free, q, ProximityBeams(o, d, clean.range + noise, config.errors.tof_sigma, clean.max_range,
                                   returned=clean.returned, sensor=sc.mount)


@pytest.mark.parametrize("seed", range(3))
def test_the_post_fit_test_flags_a_missed_edge_and_a_spurious_return_not_a_clean_sweep(seed):
    """GraphTracker.sweep_fit: a sweep as the estimate predicts it passes; the same sweep with the first five
    readings over the cube lost (the error model's missed edge) or one reading on the face 12 mm short (a
    spurious return the 16 mm gate keeps) cannot be explained by any pose the prior allows."""
    tracker, _ = _run(RubiksConfig(**SHORT, graph={"scan": "info"}))
    free, q, beams = _sweep_at_estimate(tracker, np.random.default_rng(seed))
    cost, bound = tracker.sweep_fit(Sweep(free, q, beams))
    assert cost < bound, (cost, bound)
    hits = np.flatnonzero(beams.returned)
    assert hits.size >= 6
    lost_returned = beams.returned.copy()
    lost_returned[hits[:5]] = False
    lost_range = np.where(lost_returned, beams.range, beams.max_range)
    missed = ProximityBeams(beams.origin_S, beams.direction_S, lost_range, beams.sigma, beams.max_range,
                            returned=lost_returned, sensor=beams.sensor)
    cost, bound = tracker.sweep_fit(Sweep(free, q, missed))
    assert cost > bound, (cost, bound)
    short = beams.range.copy()
    short[hits[len(hits) // 2]] -= 0.012
    spurious = ProximityBeams(beams.origin_S, beams.direction_S, short, beams.sigma, beams.max_range,
                              returned=beams.returned, sensor=beams.sensor)
    cost, bound = tracker.sweep_fit(Sweep(free, q, spurious))
    assert cost > bound, (cost, bound)


def test_info_leaves_out_a_missed_edge_the_thesis_procedure_fails_on():
    """Trial 165 of seed 0 (the first 420-scramble study's): with one sweep per regrasp the graph takes a
    missed edge at its 39th grasp event for the cube (2 of 24 beams return) and the handover misses; info
    takes that sweep for a fault, sweeps again and solves."""
    from manipgraph.scenarios.runner import trial_seed

    config = dict(methods=("graph_online",))
    _, every = _run(RubiksConfig(**config), seed=trial_seed(0, 165))
    tracker, info = _run(RubiksConfig(**config, graph={"scan": "info"}), seed=trial_seed(0, 165))
    assert not every["solved"] and every["failure"]["event"] == 39
    assert info["solved"] and info["rejected_sweeps"] >= 1 and tracker.rejected_sweeps == info["rejected_sweeps"]
