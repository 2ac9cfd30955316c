# The two-arm Rubik's cube cell of the pre-touch Rubik's cube thesis (ch. 3-4): fingertip
# ToF sensors, both arms' encoders, a head camera's cube detections.
# `manipgraph track` tracks the cube from its detections; the ToF and joint topics are read
# and validated (sensor_msgs/Range, sensor_msgs/JointState) but not yet turned into factors.
object:
  name: rubiks_cube
world_frame: base_link
cameras:
  - name: head_camera
    topic: /head_camera/cube_detection
    frame: head_camera_rgb_optical_frame
    extrinsic_sigma: 1.0e-3
ranges:
  - {name: tof_left, topic: /l_gripper/tof, frame: l_gripper_tof_frame, sigma: 0.001}
  - {name: tof_right, topic: /r_gripper/tof, frame: r_gripper_tof_frame, sigma: 0.001}
joints:
  - {name: arms, topic: /joint_states, sigma: 0.002}
policy:
  missing_frame: skip          # ToF frames appear on /tf only while a gripper is scanning
