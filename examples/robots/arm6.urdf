<?xml version="1.0"?>
<!--
  Spatial 6-joint arm, mounted on the ceiling (hanging along -z), with one passive elastic joint: the
  shoulder pitch j2 is a torsion spring in series with nothing (a compliant shoulder).  Written for servocon.
  Joints: j1 base yaw (z), j2 shoulder pitch (y, passive), j3 elbow pitch (y), j4 wrist pitch (y), j5 wrist
  yaw (z), j6 wrist pitch (y); tool0 is 0.05 m off the j6 axis and 0.1 m beyond it.  Links are cylinders
  (masses 3, 4, 2.5, 0.8, 0.6, 0.3 kg).  URDF has no joint stiffness: give it to from_urdf.

    servocon.from_urdf("arm6.urdf", passive=["j2"], springs={"j2": (50.0, 0.0)}, dampers={"j2": 1.0},
                       configuration={"j1": 0.3, "j2": 0.4, "j3": -0.9, "j4": 0.6, "j5": 0.2},
                       outputs=["tool0.x", "tool0.y", "tool0.z", "j5", "j6"])

  Expected analysis at rest at the nominal (bent) configuration, the passive shoulder in static equilibrium:
    5 inputs (tau_j1, tau_j3 ... tau_j6), 5 outputs (the tool position, j5, j6): H M^-1 B invertible,
    p = 5 = m, realization orthogonal, index 3 (the inputs need the outputs' second derivatives), not flat.
    Internal dynamics dimension 2: with the tool and the wrist held, the shoulder swings against its spring
    while j3 and j4 keep the tool in place; eigenvalues -0.57 +- 8.90i: stable (damped by d = 1 N m s/rad).
    (With the elbow j3 passive instead, the same outputs are non-minimum phase: eigenvalues -31, +73.)
-->
<robot name="arm6">
  <link name="base"/>
  <link name="link1">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="3.0"/>
      <inertia ixx="0.0052" ixy="0" ixz="0" iyy="0.0052" iyz="0" izz="0.0054"/>
    </inertial>
  </link>
  <link name="link2">
    <inertial>
      <origin xyz="0 0 -0.2" rpy="0 0 0"/>
      <mass value="4.0"/>
      <inertia ixx="0.0558333" ixy="0" ixz="0" iyy="0.0558333" iyz="0" izz="0.005"/>
    </inertial>
  </link>
  <link name="link3">
    <inertial>
      <origin xyz="0 0 -0.17" rpy="0 0 0"/>
      <mass value="2.5"/>
      <inertia ixx="0.0265208" ixy="0" ixz="0" iyy="0.0265208" iyz="0" izz="0.002"/>
    </inertial>
  </link>
  <link name="link4">
    <inertial>
      <origin xyz="0 0 -0.05" rpy="0 0 0"/>
      <mass value="0.8"/>
      <inertia ixx="0.000911667" ixy="0" ixz="0" iyy="0.000911667" iyz="0" izz="0.00049"/>
    </inertial>
  </link>
  <link name="link5">
    <inertial>
      <origin xyz="0 0 -0.04" rpy="0 0 0"/>
      <mass value="0.6"/>
      <inertia ixx="0.000455" ixy="0" ixz="0" iyy="0.000455" iyz="0" izz="0.00027"/>
    </inertial>
  </link>
  <link name="link6">
    <inertial>
      <origin xyz="0 0 -0.03" rpy="0 0 0"/>
      <mass value="0.3"/>
      <inertia ixx="0.0001575" ixy="0" ixz="0" iyy="0.0001575" iyz="0" izz="0.000135"/>
    </inertial>
  </link>
  <link name="tool0"/>
  <joint name="j1" type="revolute">
    <parent link="base"/>
    <child link="link1"/>
    <origin xyz="0 0 -0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="j2" type="revolute">
    <parent link="link1"/>
    <child link="link2"/>
    <origin xyz="0 0.12 -0.1" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="j3" type="revolute">
    <parent link="link2"/>
    <child link="link3"/>
    <origin xyz="0 -0.1 -0.4" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="j4" type="revolute">
    <parent link="link3"/>
    <child link="link4"/>
    <origin xyz="0 0.08 -0.35" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="j5" type="revolute">
    <parent link="link4"/>
    <child link="link5"/>
    <origin xyz="0 0 -0.1" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="j6" type="revolute">
    <parent link="link5"/>
    <child link="link6"/>
    <origin xyz="0 0 -0.08" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
    <limit lower="-3.05" upper="3.05" effort="80" velocity="3"/>
  </joint>
  <joint name="tool_joint" type="fixed">
    <parent link="link6"/>
    <child link="tool0"/>
    <origin xyz="0.05 0 -0.1" rpy="0 0 0"/>
  </joint>
</robot>
