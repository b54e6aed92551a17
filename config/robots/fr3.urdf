<?xml version="1.0"?>
<!--
  Franka Research 3 (FR3), 7-DoF arm with the Franka Hand TCP: kinematic model for condex-motion,
  in the same format as panda.urdf (read that file's header for the condex elements).

  Kinematics: the FR3 has the Panda's kinematic chain, Franka's documented modified-DH table
  (https://frankaemika.github.io/docs/control_parameters.html#denavithartenberg-parameters):
      d1 = 0.333, d3 = 0.316, a4 = 0.0825, a5 = -0.0825, d5 = 0.384, a7 = 0.088, flange d = 0.107 (m).
  Joint origins and axes are therefore identical to panda.urdf's; only the names (fr3_ prefix, as
  in franka_description's fr3 model) and the limits differ. At q = 0 the flange (fr3_link8) is at
  x = 0.088 m, z = 0.926 m. The Franka Hand is mounted on the flange rotated -pi/4 about z; its TCP
  (between the fingertips) is 0.1034 m along the hand's z axis.

  Limits: Franka's "Limits for Franka Research 3" (same page as above) publish two joint-space sets.

  1. The datasheet set (control-parameters-joint-fr3.csv), joints 1..7:
       q_max    =  2.7437   1.7837   2.9007  -0.1518   2.8065   4.5169   3.0159   rad
       q_min    = -2.7437  -1.7837  -2.9007  -3.0421  -2.8065   0.5445  -3.0159   rad
       dq_max   =  2.62     2.62     2.62     2.62     5.26     4.18     5.26     rad/s
       ddq_max  =  10       10       10       10       10       10       10       rad/s^2
       dddq_max =  5000     5000     5000     5000     5000     5000     5000     rad/s^3
     On the FR3 these velocity limits are position-DEPENDENT: the robot lowers the allowed joint
     velocity as a joint nears its position limits (libfranka's computeUpperLimitsJointVelocity /
     computeLowerLimitsJointVelocity), so q_max/q_min and dq_max are not a box that may be used as is.

  2. The "rectangular" set (control-parameters-joint-fr3-rectangular.csv), position-independent,
     for controllers that use one constant box per joint:
       q_max    =  2.3093   1.5133   2.4937  -0.4461   2.4800   4.2094   2.6895   rad
       q_min    = -2.3093  -1.5133  -2.4937  -2.7478  -2.4800   0.8521  -2.6895   rad
       dq_max   =  2        1        1.5      1.25     3        1.5      3        rad/s

  condex's limit enforcer (condex_motion::limits) and trajectory checks use one constant box per
  joint, so this model carries the RECTANGULAR position and velocity limits in <limit>: every state
  inside that box is inside the position-dependent envelope, while the datasheet box is not (at the
  edge of the datasheet position range the allowed velocity goes to zero). Acceleration (10 rad/s^2)
  and jerk (5000 rad/s^3) are constant on the FR3 and carried in <condex:limits>. Efforts are
  Franka's tau_max (87 Nm for joints 1-4, 12 Nm for joints 5-7), as on the Panda; condex does not
  use them.

  Note joint 6: the box used is [0.8521, 4.2094] (datasheet [0.5445, 4.5169]); the Panda's is
  [-0.0175, 3.7525], so a Panda posture with joint 6 below 0.8521 rad is not an FR3 posture.
  The home posture below is inside the rectangular box.

  Kinematic model only: no meshes, no inertias.
-->
<robot name="fr3" xmlns:condex="urn:condex:motion">
  <condex:chain base="fr3_link0" flange="fr3_link8" tcp="fr3_hand_tcp"/>
  <condex:home positions="0.0 -0.785 0.0 -2.356 0.0 1.571 0.785"/>

  <link name="fr3_link0"/>
  <link name="fr3_link1"/>
  <link name="fr3_link2"/>
  <link name="fr3_link3"/>
  <link name="fr3_link4"/>
  <link name="fr3_link5"/>
  <link name="fr3_link6"/>
  <link name="fr3_link7"/>
  <link name="fr3_link8"/>
  <link name="fr3_hand"/>
  <link name="fr3_hand_tcp"/>

  <joint name="fr3_joint1" type="revolute">
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <parent link="fr3_link0"/>
    <child link="fr3_link1"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.3093" upper="2.3093" velocity="2" effort="87"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint2" type="revolute">
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="fr3_link1"/>
    <child link="fr3_link2"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.5133" upper="1.5133" velocity="1" effort="87"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint3" type="revolute">
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <parent link="fr3_link2"/>
    <child link="fr3_link3"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.4937" upper="2.4937" velocity="1.5" effort="87"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint4" type="revolute">
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="fr3_link3"/>
    <child link="fr3_link4"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.7478" upper="-0.4461" velocity="1.25" effort="87"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint5" type="revolute">
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <parent link="fr3_link4"/>
    <child link="fr3_link5"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.4800" upper="2.4800" velocity="3" effort="12"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint6" type="revolute">
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="fr3_link5"/>
    <child link="fr3_link6"/>
    <axis xyz="0 0 1"/>
    <limit lower="0.8521" upper="4.2094" velocity="1.5" effort="12"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <joint name="fr3_joint7" type="revolute">
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <parent link="fr3_link6"/>
    <child link="fr3_link7"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.6895" upper="2.6895" velocity="3" effort="12"/>
    <condex:limits acceleration="10" jerk="5000"/>
  </joint>

  <!-- The flange: 0.107 m along link 7's z axis. -->
  <joint name="fr3_joint8" type="fixed">
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
    <parent link="fr3_link7"/>
    <child link="fr3_link8"/>
  </joint>

  <!-- The Franka Hand, mounted rotated -pi/4 about the flange's z axis. -->
  <joint name="fr3_hand_joint" type="fixed">
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
    <parent link="fr3_link8"/>
    <child link="fr3_hand"/>
  </joint>

  <!-- The hand's TCP, between the fingertips, 0.1034 m along the hand's z axis. -->
  <joint name="fr3_hand_tcp_joint" type="fixed">
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
    <parent link="fr3_hand"/>
    <child link="fr3_hand_tcp"/>
  </joint>
</robot>
