<?xml version="1.0"?>
<!--
  Universal Robots UR5e, 6-DoF arm with a Robotiq 2F-85 on its tool flange: kinematic model for
  condex-motion (`robot.model = "ur5e"`, driven through ROS 2: `arm = "ros2"`).

  Kinematics: the joint origins and axes of Universal Robots' ur_description (ur_macro.xacro with
  config/ur5e/default_kinematics.yaml), which is UR's published DH table for the UR5e:
      d1 = 0.1625, a2 = -0.425, a3 = -0.3922, d4 = 0.1333, d5 = 0.0997, d6 = 0.0996 (m),
      alpha1 = pi/2, alpha4 = pi/2, alpha5 = -pi/2.
  `base_link` is REP-103 aligned (x forward); the UR controller's own "Base" frame is `base_link`
  turned pi about z. `tool0` is the all-zeros tool frame, the pose the UR controller reports
  with no TCP offset. Joint names are ur_robot_driver's (no prefix), the names its
  /joint_states carries and its trajectory controllers take.

  The gripper: a Robotiq 2F-85 on its standard coupling, fingers closing along tool0's y axis.
  Its TCP (between the fingertips, closed) is about 0.174 m along tool0's z: measure yours and
  change `gripper_tcp`'s origin, and the grasp planner plans for it.

  Limits: position and velocity from ur_description's config/ur5e/joint_limits.yaml (UR5e user
  manual: 180 deg/s on every joint; +-360 deg, the elbow +-180 deg). UR publishes no
  acceleration or jerk limits; the acceleration is ur_description's (180 deg/s^2, for MoveIt's
  time parameterization), the jerk condex's choice (a ramp of 0.06 s to full acceleration).
  See config/robots/panda.urdf for the condex elements.

  A six-joint model fills condex's seven joint slots with a seventh held at 0 (Robot::dof).
  Kinematic model only: no meshes, no inertias.
-->
<robot name="ur5e" xmlns:condex="urn:condex:motion">
  <condex:chain base="base_link" flange="tool0" tcp="gripper_tcp"/>
  <!-- The TCP 0.49 m in front of the base and 0.43 m up, pointing down, the elbow up. -->
  <condex:home positions="0.0 -1.5708 1.5708 -1.5708 -1.5708 0.0"/>

  <link name="base_link"/>
  <link name="base_link_inertia"/>
  <link name="shoulder_link"/>
  <link name="upper_arm_link"/>
  <link name="forearm_link"/>
  <link name="wrist_1_link"/>
  <link name="wrist_2_link"/>
  <link name="wrist_3_link"/>
  <link name="flange"/>
  <link name="tool0"/>
  <link name="gripper_base"/>
  <link name="gripper_tcp"/>

  <joint name="base_link-base_link_inertia" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 3.141592653589793"/>
    <parent link="base_link"/>
    <child link="base_link_inertia"/>
  </joint>

  <joint name="shoulder_pan_joint" type="revolute">
    <origin xyz="0 0 0.1625" rpy="0 0 0"/>
    <parent link="base_link_inertia"/>
    <child link="shoulder_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <joint name="shoulder_lift_joint" type="revolute">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="shoulder_link"/>
    <child link="upper_arm_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="150"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <joint name="elbow_joint" type="revolute">
    <origin xyz="-0.425 0 0" rpy="0 0 0"/>
    <parent link="upper_arm_link"/>
    <child link="forearm_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.141592653589793" upper="3.141592653589793" velocity="3.141592653589793" effort="150"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <joint name="wrist_1_joint" type="revolute">
    <origin xyz="-0.3922 0 0.1333" rpy="0 0 0"/>
    <parent link="forearm_link"/>
    <child link="wrist_1_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <joint name="wrist_2_joint" type="revolute">
    <origin xyz="0 -0.0997 0" rpy="1.5707963267948966 0 0"/>
    <parent link="wrist_1_link"/>
    <child link="wrist_2_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <joint name="wrist_3_joint" type="revolute">
    <origin xyz="0 0.0996 0" rpy="1.5707963267948966 3.141592653589793 3.141592653589793"/>
    <parent link="wrist_2_link"/>
    <child link="wrist_3_link"/>
    <axis xyz="0 0 1"/>
    <limit lower="-6.283185307179586" upper="6.283185307179586" velocity="3.141592653589793" effort="28"/>
    <condex:limits acceleration="3.141592653589793" jerk="52.36"/>
  </joint>

  <!-- ROS-Industrial's flange (x forward) and tool0 (z out of the flange), as ur_description. -->
  <joint name="wrist_3-flange" type="fixed">
    <origin xyz="0 0 0" rpy="0 -1.5707963267948966 -1.5707963267948966"/>
    <parent link="wrist_3_link"/>
    <child link="flange"/>
  </joint>

  <joint name="flange-tool0" type="fixed">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 1.5707963267948966"/>
    <parent link="flange"/>
    <child link="tool0"/>
  </joint>

  <joint name="tool0-gripper_base" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <parent link="tool0"/>
    <child link="gripper_base"/>
  </joint>

  <joint name="gripper_base-gripper_tcp" type="fixed">
    <origin xyz="0 0 0.174" rpy="0 0 0"/>
    <parent link="gripper_base"/>
    <child link="gripper_tcp"/>
  </joint>
</robot>
