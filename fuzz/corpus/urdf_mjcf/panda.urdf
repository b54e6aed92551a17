<?xml version="1.0"?>
<!--
  Franka Emika Panda (FE-3), 7-DoF arm with the Franka Hand TCP: kinematic model for condex-motion.

  Kinematics: joint origins and axes exactly as in franka_description's panda_arm.urdf
  (frankaemika/franka_ros), which is Franka's documented modified-DH table
  (https://frankaemika.github.io/docs/control_parameters.html#denavithartenberg-parameters):
      d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange d = 0.107 (m).
  At q = 0 the flange (panda_link8) is at x = 0.088 m, z = 0.333 + 0.316 + 0.384 - 0.107 = 0.926 m.
  The Franka Hand is mounted on the flange rotated -pi/4 about z; its TCP (between the fingertips)
  is 0.1034 m along the hand's z axis.

  Limits: position and velocity in the standard URDF <limit> element (franka_description's
  joint_limits.yaml for the Panda). URDF has no acceleration or jerk fields, so each joint carries
  them in a custom element of the condex namespace (declared on <robot>; other URDF tools ignore it):

      <condex:limits acceleration="RAD_PER_S2" jerk="RAD_PER_S3"/>

  with the Panda's values from Franka's "Limits for Panda" table (same page as above).
  Two further condex elements at robot level:

      <condex:chain base="LINK" flange="LINK" tcp="LINK"/>   which links are the base, flange and TCP frames
      <condex:home positions="Q1 ... Q7"/>                   the preferred ("home") posture, radians

  Without <condex:chain>, the base is the root link, the TCP the only leaf link and the flange
  the child of the last revolute joint. Without <condex:home>, home is the middle of each range.

  Kinematic model only: no meshes, no inertias (the simulator has its own arm model).
-->
<robot name="panda" xmlns:condex="urn:condex:motion">
  <condex:chain base="panda_link0" flange="panda_link8" tcp="panda_hand_tcp"/>
  <condex:home positions="0.0 -0.785 0.0 -2.356 0.0 1.571 0.785"/>

  <link name="panda_link0"/>
  <link name="panda_link1"/>
  <link name="panda_link2"/>
  <link name="panda_link3"/>
  <link name="panda_link4"/>
  <link name="panda_link5"/>
  <link name="panda_link6"/>
  <link name="panda_link7"/>
  <link name="panda_link8"/>
  <link name="panda_hand"/>
  <link name="panda_hand_tcp"/>

  <joint name="panda_joint1" type="revolute">
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
    <condex:limits acceleration="15" jerk="7500"/>
  </joint>

  <joint name="panda_joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
    <condex:limits acceleration="7.5" jerk="3750"/>
  </joint>

  <joint name="panda_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="panda_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
    <condex:limits acceleration="12.5" jerk="6250"/>
  </joint>

  <joint name="panda_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
    <condex:limits acceleration="15" jerk="7500"/>
  </joint>

  <joint name="panda_joint6" type="revolute">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
    <condex:limits acceleration="20" jerk="10000"/>
  </joint>

  <joint name="panda_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
    <condex:limits acceleration="20" jerk="10000"/>
  </joint>

  <!-- The flange: 0.107 m along link 7's z axis. -->
  <joint name="panda_joint8" type="fixed">
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
  </joint>

  <!-- The Franka Hand, mounted rotated -pi/4 about the flange's z axis. -->
  <joint name="panda_hand_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
  </joint>

  <!-- The hand's TCP, between the fingertips, 0.1034 m along the hand's z axis. -->
  <joint name="panda_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
  </joint>
</robot>
