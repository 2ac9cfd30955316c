"""manipgraph.frontends — measurement front-ends: raw clouds and images → validated measurement records.

* :mod:`~manipgraph.frontends.icp` — ICP registration to an object model with a
  point-to-surface covariance (:class:`IcpRegistration` → :class:`PoseMeasurement`);
* :mod:`~manipgraph.frontends.matcher` — global FPFH + RANSAC + ICP matching with
  symmetry-aware hypothesis classes (:class:`FeatureMatcher` → :class:`PoseHypothesis`);
* :mod:`~manipgraph.frontends.sensor_models` — ray casting against a model and the
  pinhole depth camera; :mod:`~manipgraph.frontends.proximity_model` (IR calibration
  curve, ToF beams), :mod:`~manipgraph.frontends.tactile` (GelSight depth ↔ points),
  :mod:`~manipgraph.frontends.silhouette` (mask → rays, rendering, mask noise).
"""

from manipgraph.frontends.icp import IcpRegistration, PoseMeasurement
from manipgraph.frontends.matcher import FeatureMatcher, PoseHypothesis
from manipgraph.frontends.proximity_model import ProximityCalibration, TofSensor, beam_points
from manipgraph.frontends.sensor_models import Raycaster, depth_to_points, pixel_rays, render_depth
from manipgraph.frontends.silhouette import boundary, corrupt_mask, mask_to_rays, render_silhouette
from manipgraph.frontends.tactile import depth_image_to_patch, pad_grid, render_tactile_depth

__all__ = [
    "IcpRegistration", "PoseMeasurement", "FeatureMatcher", "PoseHypothesis",
    "ProximityCalibration", "TofSensor", "beam_points",
    "Raycaster", "depth_to_points", "pixel_rays", "render_depth",
    "boundary", "corrupt_mask", "mask_to_rays", "render_silhouette",
    "depth_image_to_patch", "pad_grid", "render_tactile_depth",
]
