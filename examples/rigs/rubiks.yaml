# The two-arm Rubik's cube cell of the pre-touch Rubik's cube thesis (ch. 3-4) as the `rubiks` scenario
# exports it (`manipgraph export rubiks`): each arm's encoders and base calibration, the fingertip ToF
# sweeps before every regrasp, and the grasp events. `manipgraph track` replays them into the grasp
# tracker (manipgraph/tracking/grasps.py): kinematic factors from the joint states, proximity factors
# from the ranges, pick-up / slip / regrasp / pinch factors from the events. These values are the
# scenario's defaults (tests/tracking/test_rubiks.py checks that they are).
object: {name: rubiks_cube}
world_frame: world
robot: {model: rubiks_cell}               # two Panda arms, 'left' and 'right', with PR2 grippers
arms:
  - {name: left, joints: left_arm, base_topic: /left_arm/base_calibration, gripper_frame: left_gripper,
     tof: left_tof}
  - {name: right, joints: right_arm, base_topic: /right_arm/base_calibration, gripper_frame: right_gripper,
     tof: right_tof}
joints:                                   # sensor_msgs/JointState, the arm's 7 joints in the model's order
  - {name: left_arm, topic: /left_arm/joint_states, sigma: 0.0002}
  - {name: right_arm, topic: /right_arm/joint_states, sigma: 0.0002}
ranges:                                   # sensor_msgs/Range, +inf = no return; beam placed in the gripper by /tf
  - {name: left_tof, topic: /left_gripper/tof, frame: left_tof, mount_frame: left_gripper, sigma: 0.001}
  - {name: right_tof, topic: /right_gripper/tof, frame: right_tof, mount_frame: right_gripper, sigma: 0.001}
grasps:
  events: /grasp/events                   # std_msgs/String: pickup ARM | home ARM | scan ARM | turn | transfer ARM
  planned: /grasp/planned                 # geometry_msgs/PoseStamped: planned G_T_O, frame ARM_gripper
  pickup_sigma: 0.002                     # m, per axis of the gripper frame G (z and x)
  turn_slip_sigma: 0.0028
  regrasp_sigma: 0.0018
  regrasp_sigma_rot: 0.0087               # rad, about the closing axis y of G
  centring_sigma: 0.004
  pinch_sigma: 0.0002
  gate: 0.016                             # m: per-beam validation gate at the predicted pose
  free_samples: 3
  robust: huber
  robust_k: 1.345
ground_truth: /ground_truth/cube          # geometry_msgs/PoseStamped: the true cube pose (simulation only)
estimator:                                # a grasp rig's default (GRASP_ESTIMATOR), written out
  kind: isam2                             # online: lm | gauss_newton | dogleg | gnc | isam2 | fixed_lag | ekf | ukf
  smoother: lm                            # the smoothed trajectory: a batch solve of the whole run
  batch: {check_observability: false}
  isam2: {relinearize_threshold: 0.01, relinearize_skip: 1, partial_relinearization_check: false, step_iterations: 0}
