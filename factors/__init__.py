"""manipgraph.factors — one factor family per module (the catalogue of docs/architecture.md).

Each constructor takes the keys, a validated record from :mod:`manipgraph.records`
and a noise spec (:func:`noise_model`, optionally with a robust kernel), and
returns a :class:`Factor` (the GTSAM factor tagged with its family).
"""

from manipgraph.factors.base import Factor, custom_factor, distinct_keys, noise_model
from manipgraph.factors.calibration import calibration_touch
from manipgraph.factors.kinematic import (
                                          joint_offset_prior,
                                          kinematic_base_factor,
                                          kinematic_calibration_factor,
                                          kinematic_noise,
                                          kinematic_pose_factor,
)
from manipgraph.factors.motion import grasp_slip, regrasp
from manipgraph.factors.proximity import proximity_range
from manipgraph.factors.silhouette import silhouette
from manipgraph.factors.support import supporting_surface
from manipgraph.factors.tactile_contact import tactile_contact
from manipgraph.factors.tactile_patch import tactile_patch
from manipgraph.factors.vision import VisibleSurface, vision_centroid, vision_pose

__all__ = [
    "Factor", "custom_factor", "distinct_keys", "noise_model",
    "vision_pose", "vision_centroid", "VisibleSurface", "silhouette", "calibration_touch", "grasp_slip", "regrasp",
    "tactile_contact", "tactile_patch", "proximity_range", "supporting_surface",
    "kinematic_pose_factor", "kinematic_base_factor", "kinematic_calibration_factor", "joint_offset_prior", "kinematic_noise",
]
