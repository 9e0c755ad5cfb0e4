<?xml version="1.0"?>
<!--
  Pendubot: the links of the acrobot (l = 1 m, m = 1 kg, centre at l/2, J_C = m l^2/12 about the joint axis y)
  hanging along -z under gravity; "shoulder" is driven by tau_shoulder, "elbow" is passive.  Written for servocon.

  Expected analysis with the output y = atan2(-tip.x, -tip.z) (the angle of the end point seen from the
  shoulder), at rest hanging down, where y = shoulder + kappa elbow to first order, kappa = l2 / (l1 + l2) = 1/2:
    H M^-1 B = (M22 - kappa M21) / det M = (J2 + m2 s2^2 - kappa (J2 + m2 s2^2 + m2 l1 s2)) / det M
             = (1/3 - 5/12) / det M < 0  ->  p = 1 = m, realization orthogonal, index 3,
    internal dynamics dimension 2.  Zero dynamics (end point held): (M22 - kappa M21) elbow'' =
    -m2 s2 g (1 - kappa) elbow with M22 - kappa M21 = -1/12 kg m^2: real eigenvalues
    +-sqrt(m2 s2 g (1 - kappa) / (kappa M21 - M22)) = +-sqrt(29.43) = +-5.425, internal dynamics unstable
    (non-minimum phase).
-->
<robot name="pendubot">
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
