"""manipgraph.frontends — measurement front-ends: raw clouds and images → validated measurement records.

* :mod:`~manipgraph.frontends.icp` — ICP registration to an object model with a
  point-to-surface covariance (:class:`IcpRegistration` → :class:`PoseMeasurement`);
* :mod:`~manipgraph.frontends.matcher` — global FPFH + RANSAC + ICP matching with
  symmetry-aware hypothesis classes (:class:`FeatureMatcher` → :class:`PoseHypothesis`);
* :mod:`~manipgraph.frontends.camera` — pinhole pixel rays and depth image → points;
  :mod:`~manipgraph.frontends.proximity_model` (IR calibration curve and its inverse, ToF hits),
  :mod:`~manipgraph.frontends.tactile` (GelSight depth → points),
  :mod:`~manipgraph.frontends.silhouette` (mask → rays);
* :mod:`~manipgraph.frontends.template` — the in-hand template matcher (autoencoder features, cosine
  similarity, coarse-to-fine → :class:`PoseHypothesis`); imported on its own, it loads torch.

Front-ends never simulate: rendering and sensor noise live in :mod:`manipgraph.sim`.
"""

from manipgraph.frontends.camera import DepthPoints, depth_to_points, pixel_rays
from manipgraph.frontends.icp import IcpRegistration, PoseMeasurement
from manipgraph.frontends.matcher import FeatureMatcher, PoseHypothesis
from manipgraph.frontends.proximity_model import ProximityCalibration, beam_points
from manipgraph.frontends.silhouette import boundary, mask_to_rays
from manipgraph.frontends.tactile import depth_image_to_patch, pad_grid

__all__ = [
    "IcpRegistration", "PoseMeasurement", "FeatureMatcher", "PoseHypothesis",
    "DepthPoints", "ProximityCalibration", "beam_points", "depth_to_points", "pixel_rays",
    "boundary", "mask_to_rays", "depth_image_to_patch", "pad_grid",
]
