# The can setup of the Tiago GelSight thesis (§4.3) as the `can` scenario exports it
# (`manipgraph export can`): a head camera's pose detections, one GelSight pad on the
# gripper (its depth image and its proprioceptive pose), the true can pose.
object:
  name: tomato_soup_can
  initial_fit: lateral_surface   # fit patches to the side wall first (a rim patch is not pulled onto a cap)
world_frame: world
cameras:
  - name: head_camera
    topic: /head_camera/detection        # geometry_msgs/PoseWithCovarianceStamped, frame head_camera
    frame: head_camera                   # placed in the world by /tf_static
    extrinsic_sigma: 1.0e-6              # m / rad: the camera extrinsic is known
tactile:
  - name: gelsight_0
    topic: /gelsight_0/depth             # sensor_msgs/Image, 64FC1 (or 32FC1), metres of indentation
    pose_topic: /gelsight_0/pose         # PoseWithCovarianceStamped in world: the pad pose from proprioception
    pixel_pitch: 0.000232                # m per pixel: the pad's 0.058 mm pitch on every 4th pixel
    max_depth: 0.0015
    depth_sigma: 2.0e-5
    patch_sigma: 2.271282645931801e-05   # the can scenario's: 20 µm pixels correlated over 0.1 mm on 0.232 mm points (docs/tactile-noise.md)
    point_kernel: huber
    point_k: 1.345
ground_truth: /ground_truth/object       # geometry_msgs/PoseStamped: the true can pose (simulation only)
estimator:                               # a detection rig's default (DETECTION_ESTIMATOR), written out
  kind: isam2                            # online: lm | gauss_newton | dogleg | gnc | isam2 | fixed_lag | ekf | ukf
  smoother: dogleg                       # the smoothed trajectory (and each step's initial fit)
  batch: {max_iterations: 50}
policy:
  out_of_order: raise
  duplicate_stamp: raise
  unknown_encoding: raise
  missing_frame: raise
  missing_topic: raise
  bad_measurement: raise
