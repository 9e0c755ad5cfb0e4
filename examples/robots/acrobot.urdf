<?xml version="1.0"?>
<!--
  Acrobot: two uniform links (l = 1 m, m = 1 kg, centre at l/2, J_C = m l^2/12 about the joint axis y) hanging
  along -z under gravity; "shoulder" (link 1 against the base) is passive, "elbow" (link 2 against link 1) is
  driven by tau_elbow.  Written for servocon.

  Expected analysis with the output y = shoulder + elbow (the absolute angle of link 2), at rest hanging down:
    H M^-1 B = (M11 - M12) / det M = (J1 + m1 s1^2 + m2 l1^2 + m2 l1 s2 cos(elbow)) / det M > 0  ->  p = 1 = m,
    realization orthogonal, index 3, internal dynamics dimension 2 (f - m = 1 passive coordinate).
    Zero dynamics (link 2 held at its angle): (M11 - M12) shoulder'' = -(m1 s1 + m2 l1) g shoulder, an undamped
    oscillation: eigenvalues +-i sqrt((m1 s1 + m2 l1) g / (J1 + m1 s1^2 + m2 l1^2 + m2 l1 s2)) = +-2.833i,
    internal dynamics marginal.
-->
<robot name="acrobot">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.08333333333333333" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.08333333333333333" ixy="0" ixz="0" iyy="0.08333333333333333" iyz="0" izz="0.001"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="shoulder" type="continuous">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="elbow" type="continuous">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0 -1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="link2"/>
    <child link="tip"/>
    <origin xyz="0 0 -1" rpy="0 0 0"/>
  </joint>
</robot>
