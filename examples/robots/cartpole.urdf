<?xml version="1.0"?>
<!--
  Cart-pole: a cart (1 kg) on a rail along x driven by the force tau_cart, and a uniform pole (m = 0.5 kg,
  l = 1 m, centre at l/2, J_C = m l^2/12 about the pivot axis y) hanging along -z on the passive joint "pole".
  Written for servocon.

  Expected analysis with the output y = cart (the cart position), at rest hanging down:
    H M^-1 B = (M^-1)_11 > 0  ->  p = 1 = m, realization orthogonal, index 3, internal dynamics dimension 2.
    Zero dynamics (cart held): the pole is a physical pendulum, (J_C + m s^2) pole'' = -m g s pole,
    eigenvalues +-i sqrt(m g s / (J_C + m s^2)) = +-i sqrt(14.715) = +-3.836i: internal dynamics marginal.
-->
<robot name="cartpole">
  <link name="rail"/>
  <link name="cart">
    <inertial>
      <origin xyz="0 0 0" rpy="0 0 0"/>
      <mass value="1.0"/>
      <inertia ixx="0.01" ixy="0" ixz="0" iyy="0.01" iyz="0" izz="0.01"/>
    </inertial>
  </link>
  <link name="pole_link">
    <inertial>
      <origin xyz="0 0 -0.5" rpy="0 0 0"/>
      <mass value="0.5"/>
      <inertia ixx="0.041666666666666664" ixy="0" ixz="0" iyy="0.041666666666666664" iyz="0" izz="0.0005"/>
    </inertial>
  </link>
  <link name="tip"/>
  <joint name="cart" type="prismatic">
    <parent link="rail"/>
    <child link="cart"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="1 0 0"/>
    <limit lower="-2" upper="2" effort="100" velocity="5"/>
  </joint>
  <joint name="pole" type="continuous">
    <parent link="cart"/>
    <child link="pole_link"/>
    <origin xyz="0 0 0" rpy="0 0 0"/>
    <axis xyz="0 1 0"/>
  </joint>
  <joint name="tip_joint" type="fixed">
    <parent link="pole_link"/>
    <child link="tip"/>
    <origin xyz="0 0 -1" rpy="0 0 0"/>
  </joint>
</robot>
