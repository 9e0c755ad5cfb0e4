<?xml version="1.0"?>
<!--
  Planar 3-link arm with an elastic joint: three uniform links (m = 1 kg, l = 0.5 m, centre at l/2,
  J_C = m l^2/12 about the joint axis y) hanging along -z under gravity.  j1 and j2 are driven
  (tau_j1, tau_j2); j3 is passive and elastic: URDF has no joint stiffness, so give it to from_urdf,
  springs={"j3": (10.0, 0.0)} (10 N m/rad, rest at 0).  Written for servocon.

  Expected analysis with the outputs y = (j1, j2) (the driven joints), at rest hanging down:
    H M^-1 B = the upper 2x2 block of M^-1, invertible  ->  p = 2 = m, realization orthogonal, index 3,
    internal dynamics dimension 2.  Zero dynamics (j1, j2 held): link 3 swings about j3 against the spring
    and gravity, (J_C + m s^2) j3'' = -(c + m g s) j3, eigenvalues +-i sqrt((c + m g s) / (J_C + m s^2))
    = +-i sqrt(12.4525 / 0.083333) = +-12.224i: internal dynamics marginal (undamped).
-->
<robot name="elastic_arm3">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020833333333333332" ixy="0" ixz="0" iyy="0.020833333333333332" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020833333333333332" ixy="0" ixz="0" iyy="0.020833333333333332" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 -0.25" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.020833333333333332" ixy="0" ixz="0" iyy="0.020833333333333332" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="tool0"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="3.14" effort="50" velocity="10"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="3.14" effort="50" velocity="10"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.14" upper="3.14" effort="50" velocity="10"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link3"/>
    <child link="tool0"/>
    <origin xyz="0 0 -0.5" rpy="0 0 0"/>
  </joint>
</robot>
