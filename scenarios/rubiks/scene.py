"""What a rubiks trial shows in its 3-D recording (:mod:`manipgraph.io.recording`): one step per grasp event.

Per method ``M`` (each runs its own closed loop, so each has its own truth):

* a 3-D view of its own, ``M``, showing ``world/M``: ``world/M/truth`` — the cube at its true pose (its grey
  edges), ``world/M/estimate`` — at the method's estimate (coloured), with iSAM2's 3σ position ellipsoid for
  ``graph_online``;
* ``world/M/holder`` — the holding PR2 gripper (its URDF's meshes, at a fixed opening), ``world/M/scanner``
  and ``world/M/tof`` — the scanning gripper and its ToF sweep (true poses), beams coloured by what the method
  kept; from a failed grasp on, ``world/M`` is cleared (the method's run ended there);
* plots ``rmsd_xz/M`` (the trial's per-event error, thesis ch. 3.5.3), ``position_error/M`` (m, world
  frame), ``rotation_error/M`` (rad) and ``nees/M`` (6-DoF, where the method has a covariance);
  ``chi2/M/<family>`` and ``dof/M/<family>`` where the method weighs factors, every ``CHI2_EVERY``-th
  event (``graph_online``: iSAM2's graph so far at its current estimate);
* view ``graph_batch``: ``world/graph_batch/estimate`` — the cube at ``graph_batch``'s smoothed pose of each
  event of ``graph_online``'s run (the whole run's factors, solved after it) with its 3σ ellipsoid, beside
  that run's truth (``world/graph_batch/truth``); plots ``rmsd_xz/graph_batch``,
  ``position_error/graph_batch``, ``rotation_error/graph_batch``, ``nees/graph_batch`` and, at the last
  event, ``chi2/graph_batch/<family>``;
* events: every regrasp and turn, the beams the gate rejected, a failed grasp, iSAM2 rebuilds and
  relinearisations, factors the tracker rejected.
"""

from __future__ import annotations

import numpy as np

from manipgraph import metrics
from manipgraph.estimators.consistency import nees, pose_error
from manipgraph.io.recording import GREY
from manipgraph.scenarios.rubiks.frames import cube_model
from manipgraph.scenarios.rubiks.methods import Tracker
from manipgraph.scenarios.rubiks.sensing import Sweep
from manipgraph.scenarios.rubiks.world import World

GRIPPER_OPENING = 0.25  # rad: the PR2 gripper as drawn (the world does not model its opening)
CHI2_EVERY = 4  # events between two χ² reports: each evaluates the whole graph (docs/recording.md: its cost)
PLOTS = ("rmsd_xz", "position_error", "rotation_error", "nees", "chi2", "dof")
COLORS = {"baseline": (235, 130, 30, 255), "pretouch_reset": (160, 80, 210, 255), "graph_online": (40, 110, 230, 255),
          "graph_batch": (20, 170, 160, 255)}


def log_event(record, tracker: Tracker, world: World, event: int, kind: str, rmsd: float,
              scan: tuple[np.ndarray, Sweep] | None) -> None:
    """Grasp event ``event`` of ``tracker``'s run: poses, the sweep ``scan`` (the scanning arm's commanded
    joints, the sweep) if one was made, the errors, and the event's kind (``turn`` or the transfer's reason)."""
    m = tracker.name
    color = COLORS.get(m, GREY)
    record.view(m, show=[m], active=m == "graph_online")
    record.step(event)
    W_T_O, W_T_O_hat, cov = world.W_T_O(), tracker.W_T_O(), tracker.covariance()
    record.object_pose(f"{m}/truth", cube_model(), W_T_O, color=GREY, outline=True)
    record.object_pose(f"{m}/estimate", cube_model(), W_T_O_hat, covariance=cov, color=color)
    _gripper(record, f"{m}/holder", world, world.holder, world.W_T_G_home(world.holder))
    if scan is not None:
        q, sweep = scan
        W_T_S = world.W_T_G(sweep.arm, q)
        _gripper(record, f"{m}/scanner", world, sweep.arm, W_T_S)
        record.proximity(f"{m}/tof", W_T_S, sweep.beams, used=tracker.used_beams)
        if tracker.used_beams is not None and not tracker.used_beams.all():
            left_out = ~tracker.used_beams
            returns = int((left_out & sweep.beams.returned).sum())
            record.event(f"{m} event {event}: the gate rejected {returns} of {int(sweep.beams.returned.sum())} "
                         f"returns (amber) and left out {int(left_out.sum()) - returns} beams without a return "
                         "that pass clear of the cube (red)", level="WARN" if returns else "INFO")
    record.scalar(f"rmsd_xz/{m}", rmsd, color)
    record.scalar(f"position_error/{m}", metrics.position_error(W_T_O, W_T_O_hat), color)
    record.scalar(f"rotation_error/{m}", metrics.rotation_error(W_T_O, W_T_O_hat), color)
    if cov is not None:
        record.scalar(f"nees/{m}", nees(pose_error(W_T_O, W_T_O_hat), cov), color)
    report = tracker.report() if event % CHI2_EVERY == 1 else None
    if report is not None:
        record.report(m, report)
    record.event(f"{m} event {event}: {'face turn' if kind == 'turn' else f'regrasp ({kind})'}")


def log_failure(record, tracker: Tracker, failure: dict) -> None:
    """The grasp that missed the cube by more than the tolerance (the solve stops there)."""
    offset = ", ".join(f"{1e3 * v:.1f}" for v in failure["offset_m"])
    record.step(failure["event"])
    record.event(f"{tracker.name} event {failure['event']}: {failure['kind']} grasp failed, in-hand x, z offset "
                 f"({offset}) mm; its run ends here", level="ERROR")
    record.step(failure["event"] + 1)
    record.clear(tracker.name)


def _gripper(record, name: str, world: World, arm, W_T_G) -> None:
    """``arm``'s PR2 gripper at gripper pose ``W_T_G``, drawn at :data:`GRIPPER_OPENING`."""
    ca = world.arm(arm)
    record.robot(name, ca.gripper, [GRIPPER_OPENING], W_T_G.compose(ca.G_T_P))



def log_smoothed(record, estimate, event_keys: dict[int, tuple[int, int]], truths: dict, rmsd: list[float]) -> None:
    """``graph_batch``: the smoothed cube pose at every event of ``graph_online``'s run (``event_keys``: event →
    (X key, G key); ``truths``: event → (true in-hand pose, true world pose)), its errors, and its report at the
    last event."""
    record.view("graph_batch", show=["graph_batch"])
    for (k, (x, _)), r in zip(sorted(event_keys.items()), rmsd):
        record.step(k)
        W_T_O, W_T_O_hat, cov = truths[k][1], estimate.pose(x), estimate.covariance(x)
        record.object_pose("graph_batch/truth", cube_model(), W_T_O, color=GREY, outline=True)
        record.object_pose("graph_batch/estimate", cube_model(), W_T_O_hat, covariance=cov,
                           color=COLORS["graph_batch"])
        color = COLORS["graph_batch"]
        record.scalar("rmsd_xz/graph_batch", r, color)
        record.scalar("position_error/graph_batch", metrics.position_error(W_T_O, W_T_O_hat), color)
        record.scalar("rotation_error/graph_batch", metrics.rotation_error(W_T_O, W_T_O_hat), color)
        record.scalar("nees/graph_batch", nees(pose_error(W_T_O, W_T_O_hat), cov), color)
    record.report("graph_batch", estimate.report())
