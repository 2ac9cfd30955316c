"""manipgraph.factors — one factor family per module (the catalogue of docs/architecture.md).

Each constructor takes the keys (``<frame>_key`` arguments, e.g. ``vision_pose(C_key, X_key, …)``),
a validated record from :mod:`manipgraph.records` and a noise spec (:func:`noise_model`, optionally
with a robust kernel), and returns a :class:`Factor` (the GTSAM factor tagged with its family).
The family names are the constants below (``FAMILIES`` lists them): estimators report residuals
per family, and ``known_inliers`` names them.
"""

from manipgraph.factors.base import Factor, custom_factor, distinct_keys, noise_model
from manipgraph.factors.calibration import CALIBRATION_TOUCH, calibration_touch
from manipgraph.factors.kinematic import (
    KINEMATIC,
    joint_offset_prior,
    kinematic_base_factor,
    kinematic_calibration_factor,
    kinematic_noise,
    kinematic_pose_factor,
)
from manipgraph.factors.motion import GRASP_PRIOR, GRASP_SLIP, REGRASP, grasp_prior, grasp_slip, regrasp
from manipgraph.factors.proximity import PROXIMITY_RANGE, proximity_range
from manipgraph.factors.silhouette import SILHOUETTE, silhouette
from manipgraph.factors.support import SUPPORTING_SURFACE, supporting_surface
from manipgraph.factors.tactile_contact import TACTILE_CONTACT, tactile_contact
from manipgraph.factors.tactile_patch import TACTILE_PATCH, tactile_patch
from manipgraph.factors.vision import (
    VISION_CENTROID,
    VISION_POSE,
    VisibleSurface,
    vision_centroid,
    vision_pose,
    vision_pose_known,
)

FAMILIES = (VISION_POSE, VISION_CENTROID, SILHOUETTE, CALIBRATION_TOUCH, GRASP_SLIP, REGRASP, GRASP_PRIOR,
            TACTILE_CONTACT, TACTILE_PATCH, PROXIMITY_RANGE, SUPPORTING_SURFACE, KINEMATIC)

__all__ = [
    "Factor", "custom_factor", "distinct_keys", "noise_model", "FAMILIES",
    "VISION_POSE", "VISION_CENTROID", "SILHOUETTE", "CALIBRATION_TOUCH", "GRASP_SLIP", "REGRASP", "GRASP_PRIOR",
    "TACTILE_CONTACT", "TACTILE_PATCH", "PROXIMITY_RANGE", "SUPPORTING_SURFACE", "KINEMATIC",
    "vision_pose", "vision_pose_known", "vision_centroid", "VisibleSurface", "silhouette", "calibration_touch",
    "grasp_slip", "regrasp", "grasp_prior", "tactile_contact", "tactile_patch", "proximity_range", "supporting_surface",
    "kinematic_pose_factor", "kinematic_base_factor", "kinematic_calibration_factor", "joint_offset_prior",
    "kinematic_noise",
]
