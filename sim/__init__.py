"""manipgraph.sim — everything that produces synthetic sensor data and ground truth.

* :mod:`~manipgraph.sim.raycast` — :class:`Raycaster`, rays against a model refined on its SDF;
* :mod:`~manipgraph.sim.camera` — depth images and silhouettes (:func:`render_depth`, :func:`render_silhouette`);
* :mod:`~manipgraph.sim.masks` — binarisation noise (:func:`corrupt_mask`);
* :mod:`~manipgraph.sim.tactile` — GelSight depth images (:func:`render_tactile_depth`);
* :mod:`~manipgraph.sim.tof` — ToF proximity beams (:class:`TofSensor`);
* :mod:`~manipgraph.sim.transparent` — SilRef's data: hand grasps and their contacts, finger occlusion,
  transparent depth, SAM2- and YOLO-like masks;
* :mod:`~manipgraph.sim.scene` — a user's object in a gripper on an arm, seen and touched (:class:`GraspScene`);
* :mod:`~manipgraph.sim.scans` — pre-touch scan regions and their ToF perimeter scans;
* :mod:`~manipgraph.sim.pose_graph` — outlier loop closures for the robust-estimation benchmarks;
* :mod:`~manipgraph.sim.workload` — the estimator benchmark workload;
* :mod:`~manipgraph.sim.templates` — the in-hand rig, template banks and encoder training (imported on its own).

Nothing below this layer (core, factors, front-ends, robots, estimators) imports it;
``tests/test_layers.py`` enforces that.
"""

from manipgraph.sim.camera import render_depth, render_silhouette
from manipgraph.sim.masks import corrupt_mask
from manipgraph.sim.raycast import Raycaster
from manipgraph.sim.tactile import render_tactile_depth
from manipgraph.sim.tof import TofSensor

__all__ = ["Raycaster", "render_depth", "render_silhouette", "corrupt_mask", "render_tactile_depth", "TofSensor"]
