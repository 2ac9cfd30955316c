"""One object's world: the object on the table, the miscalibrated head camera's cloud, and the scans.

Pre-touch Rubik's cube thesis, §5.4.  Frames: W is the table (z = 0, +z up;
the scanning arm's frame, taken as exact), O the object, C the head camera.

* The object rests on the table at a random yaw and a position within
  ``placement`` of the origin: ``W_T_O = (Rz(ψ), (x, y, h/2))``.
* The true camera ``W_T_C = W_T_C⁰ · Exp(ξ)``, ξ ~ N(0, diag(σ_rot², σ_t²))
  in the camera body frame: the robot believes the nominal extrinsic W_T_C⁰ —
  the miscalibration the pre-touch scans must recover.
* The Kinect-class depth image (:func:`manipgraph.sim.camera.render_depth`,
  noise along each ray) becomes the object's cloud ``p_C``
  (:func:`manipgraph.frontends.camera.depth_to_points`; the table is not
  rendered, i.e. it is segmented away), which the robot places with the
  nominal extrinsic: ``K_W = W_T_C⁰ · p_C``.  That cloud makes the top-down
  height image the rectangles are drawn in, the object's bounding rectangle
  and, registered to the model with the library's ICP
  (:class:`manipgraph.frontends.icp.IcpRegistration`), the object's Kinect
  pose ``C_T_O`` with its covariance.

The error every method is scored by is the thesis's (§5.4.1): the mean
distance between corresponding points of the estimated and the true
alignment, over the object's Kinect cloud — ``mean ‖W_T_Ĉ p_C − W_T_C p_C‖``
for an estimated extrinsic ``W_T_Ĉ``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import gtsam
import numpy as np

from manipgraph import objects, se3
from manipgraph.errors import EstimationError, MeasurementError
from manipgraph.frontends.icp import PoseMeasurement
from manipgraph.objects.model import ObjectModel
from manipgraph.scenarios import harness
from manipgraph.scenarios.pretouch.config import PretouchConfig
from manipgraph.sim.scans import Rectangle, Scan, TopImage, expected_scans, perimeter_scan, scan_path
from manipgraph.sim.tof import TofSensor


def model(name: str) -> ObjectModel:
    return objects.get(name)


def raycaster(name: str):
    return harness.raycaster(objects.get(name))


@lru_cache(maxsize=32)
def kinect_icp(name: str):
    """The Kinect-cloud registration of ``name`` (the library's ICP front-end), built once per process."""
    from manipgraph.frontends.icp import IcpRegistration

    return IcpRegistration(model(name), max_correspondence_distance=0.02, n_model_points=5000)


def kinect_fit(config: PretouchConfig, name: str, points: np.ndarray, start: gtsam.Pose3) -> PoseMeasurement:
    """The object's Kinect pose: ICP of its cloud ``points`` (camera frame) from the detector's ``start``, restarted
    from that fit moved by ±``kinect.icp_restarts`` × the detector's σ along each axis; the fit of lowest truncated
    cost (mean of min(d, 3σ)² over the points' distances d to the model, σ the depth noise) is kept, and refined
    under ``kinect.icp_noise`` ("ray": σ along each pixel's ray, as the depth image has it).

    One start is not enough where the model has two near-fits a detector error apart: the wallet's cloud,
    started 1 cm / 0.05 rad off, slid to the other side of its 4 mm flap in 2 of 10 worlds (1.9 cm and
    0.04–0.06 rad off, Mahalanobis² 60,000–67,000 under the fit's own covariance, fitness 0.93–0.95 against
    1.00, inlier RMSE 2.1 mm against 1.4), the controller's in 2 of 10 (0.31–0.45 rad); the restarts find the
    right fit in all four (docs/scenarios/pretouch.md)."""
    k = config.kinect
    icp, sigma = kinect_icp(name), max(k.depth_sigma, 1e-4)
    m = model(name)

    def cost(fit: PoseMeasurement) -> float:
        d = np.abs(m.sdf(se3.inverse_transform_points(fit.M_T_O, points)))
        return float(np.mean(np.minimum(d, 3.0 * sigma) ** 2))

    first = best = icp.register(points, start, sigma, noise="surface")
    best_cost = cost(best)
    step = np.array([k.pose_init_rotation] * 3 + [k.pose_init_translation] * 3)
    for scale in k.icp_restarts:
        for axis in range(6):
            for sign in (-1.0, 1.0):
                xi = np.zeros(6)
                xi[axis] = sign * scale * step[axis]
                try:
                    fit = icp.register(points, first.M_T_O.compose(se3.expmap(xi)), sigma, noise="surface")
                except EstimationError:  # a restart that does not converge is not a candidate
                    continue
                c = cost(fit)
                if c < (1.0 - k.restart_improvement) * best_cost:
                    best, best_cost = fit, c
    return best if k.icp_noise == "surface" else icp.register(points, best.M_T_O, sigma, noise="ray")


def intrinsics(config: PretouchConfig) -> np.ndarray:
    k = config.kinect
    c = k.image_px / 2.0
    return np.array([[k.focal_px, 0.0, c], [0.0, k.focal_px, c], [0.0, 0.0, 1.0]])


def nominal_camera(config: PretouchConfig, target: np.ndarray) -> gtsam.Pose3:
    """The believed extrinsic ``W_T_C⁰``: ``distance`` from ``target``, ``elevation`` above the table, from −x."""
    k = config.kinect
    eye = target + k.distance * np.array([-np.cos(k.elevation), 0.0, np.sin(k.elevation)])
    return se3.look_at(eye, target)


@dataclass(frozen=True)
class ObjectWorld:
    """Everything one object's trial knows (``W_T_O``, ``W_T_C`` are the truth, hidden from the methods)."""

    name: str
    W_T_O: gtsam.Pose3
    W_T_C: gtsam.Pose3
    W_T_C_nominal: gtsam.Pose3
    p_C: np.ndarray
    kinect_pose: PoseMeasurement
    image: TopImage
    box: np.ndarray
    scan_height: float

    @property
    def K_W(self) -> np.ndarray:
        """The Kinect cloud as the robot places it (nominal extrinsic)."""
        return se3.transform_points(self.W_T_C_nominal, self.p_C)

    @property
    def W_T_O_kinect(self) -> gtsam.Pose3:
        """The object pose the Kinect alone gives (nominal extrinsic)."""
        return self.W_T_C_nominal.compose(self.kinect_pose.M_T_O)

    def alignment_error(self, W_T_C_estimate: gtsam.Pose3) -> float:
        """The thesis's error: mean distance between the cloud under the estimated and the true extrinsic."""
        est = se3.transform_points(W_T_C_estimate, self.p_C)
        return float(np.mean(np.linalg.norm(est - se3.transform_points(self.W_T_C, self.p_C), axis=1)))


def tof_sensor(config: PretouchConfig) -> TofSensor:
    return TofSensor(sigma=config.tof.sigma, sigma_outside=3.0 * config.tof.sigma)


def build(config: PretouchConfig, name: str, rng: np.random.Generator) -> ObjectWorld:
    """One object's world from ``rng`` (placement, miscalibration, depth noise, Kinect-ICP start)."""
    from manipgraph.frontends.camera import depth_to_points
    from manipgraph.sim.camera import render_depth

    m = model(name)
    k = config.kinect
    xy = rng.uniform(-config.placement, config.placement, 2)
    W_T_O = gtsam.Pose3(gtsam.Rot3.Rz(rng.uniform(0.0, 2.0 * np.pi)), np.array([*xy, m.extent[2] / 2.0]))
    W_T_C0 = nominal_camera(config, np.array([0.0, 0.0, m.extent[2] / 2.0]))
    xi = np.concatenate([rng.normal(0.0, k.miscalibration_rotation, 3),
                         rng.normal(0.0, k.miscalibration_translation, 3)])
    W_T_C = W_T_C0.compose(se3.expmap(xi))
    C_T_O = W_T_C.between(W_T_O)
    depth = render_depth(raycaster(name), C_T_O, intrinsics(config), (k.image_px, k.image_px),
                         sigma=k.depth_sigma, rng=rng)
    p_C = depth_to_points(depth, intrinsics(config))
    if len(p_C) < 50:
        raise MeasurementError(f"{name}: the Kinect sees only {len(p_C)} points of it; enlarge kinect.image_px")
    start = C_T_O.compose(se3.expmap(np.concatenate([rng.normal(0.0, k.pose_init_rotation, 3),
                                                     rng.normal(0.0, k.pose_init_translation, 3)])))
    kinect_pose = kinect_fit(config, name, p_C[::k.stride ** 2], start)
    K_W = se3.transform_points(W_T_C0, p_C)
    n = int(round(config.image.size / config.image.pitch))
    corner = (-config.image.size / 2.0, -config.image.size / 2.0)
    image = TopImage.from_points(K_W, corner, config.image.pitch, (n, n))
    if not image.object_mask(config.image.min_height).any():
        # A downward miscalibration has sunk a flat object into the believed table: nothing stands above
        # min_height, so the table is segmented at the cloud's lowest point instead (a real segmentation
        # fits the table it sees; here the cloud holds the object only).
        image = TopImage.from_points(K_W - np.array([0.0, 0.0, K_W[:, 2].min()]), corner, config.image.pitch, (n, n))
    box = image.bounding_rectangle(config.image.min_height)
    return ObjectWorld(name, W_T_O, W_T_C, W_T_C0, p_C, kinect_pose, image, box,
                       float(K_W[:, 2].max() + config.tof.clearance))


def spacing(config: PretouchConfig, world: ObjectWorld, rect: Rectangle) -> float:
    """m: the sample spacing that puts ``tof.samples`` samples on ``rect``'s perimeter."""
    return 2.0 * (rect.w + rect.h) * world.image.pitch / config.tof.samples


def scan_rectangle(config: PretouchConfig, world: ObjectWorld, rect: Rectangle,
                   rng: np.random.Generator | None) -> Scan:
    """The ToF scan of ``tof.samples`` points along ``rect``'s perimeter, the object at its true pose."""
    return perimeter_scan(raycaster(world.name), world.W_T_O, world.image, rect, world.scan_height,
                          tof_sensor(config), rng, spacing=spacing(config, world, rect))


def predicted_scans(config: PretouchConfig, world: ObjectWorld, rects: list[Rectangle], W_T_O: gtsam.Pose3
                    ) -> list[Scan | None]:
    """The noise-free scans of ``rects`` were the object at ``W_T_O`` (one ray cast for all; None: all miss)."""
    for rect in rects:
        rect.check_inside(world.image.shape)
    paths = [world.image.to_table(r.perimeter(spacing(config, world, r) / world.image.pitch)) for r in rects]
    return expected_scans(raycaster(world.name), W_T_O, paths, world.scan_height, tof_sensor(config))


def line_scan(config: PretouchConfig, world: ObjectWorld, rng: np.random.Generator) -> Scan:
    """Chapter 4's scan: a straight line of ``line.samples`` points along the object's longest top-view axis.

    The line runs along the principal axis of the object's pixels through the object
    pixel nearest their centroid (a bent banana's centroid lies off the banana),
    ``line.overhang`` beyond them at each end — the trajectory "likely to capture
    distinctive features" the thesis's experimenter chose by hand.
    """
    mask = world.image.object_mask(config.image.min_height)
    v, u = np.nonzero(mask)
    xy = world.image.to_table(np.column_stack([u, v]) + 0.5)
    centroid = xy.mean(axis=0)
    centre = xy[np.argmin(np.linalg.norm(xy - centroid, axis=1))]
    _, vecs = np.linalg.eigh(np.cov((xy - centroid).T))
    axis = vecs[:, -1]
    extent = np.abs((xy - centre) @ axis).max() * (1.0 + config.line.overhang)
    s = np.linspace(-extent, extent, config.line.samples)
    return scan_path(raycaster(world.name), world.W_T_O, centre + s[:, None] * axis, world.scan_height,
                     tof_sensor(config), rng)
