<?xml version="1.0"?>
<!-- Franka Emika Panda with hand, written from shared/panda/PANDA.md (franka_description kinematics,
     Franka datasheet limits, VAMP-style collision spheres). Collision geometry is spheres only: every
     <collision><sphere> below is one sphere of the self-collision model (59 in all). The fingers are fixed
     fully open (0.04 m each), as the collision model assumes. Acceleration and jerk limits, which URDF has no
     field for, and the checked self-collision link pairs live beside this file in panda.robot.json. -->
<robot name="panda">
  <link name="panda_link0">
    <collision><origin xyz="0 0 0.05" rpy="0 0 0"/><geometry><sphere radius="0.08"/></geometry></collision>
  </link>
  <link name="panda_link1">
    <collision><origin xyz="0 -0.08 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 -0.03 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 -0.12" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 -0.17" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link2">
    <collision><origin xyz="0 0 0.03" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 0.08" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 -0.12 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 -0.17 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
  </link>
  <link name="panda_link3">
    <collision><origin xyz="0 0 -0.1" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 -0.06" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.08 0.06 0" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
    <collision><origin xyz="0.08 0.02 0" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
  </link>
  <link name="panda_link4">
    <collision><origin xyz="-0.08 0.095 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 0.02" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
    <collision><origin xyz="0 0 0.06" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
    <collision><origin xyz="-0.08 0.06 0" rpy="0 0 0"/><geometry><sphere radius="0.055"/></geometry></collision>
  </link>
  <link name="panda_link5">
    <collision><origin xyz="0 0.055 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0.075 0" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0 -0.22" rpy="0 0 0"/><geometry><sphere radius="0.06"/></geometry></collision>
    <collision><origin xyz="0 0.05 -0.18" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.01 0.08 -0.14" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="0.01 0.085 -0.11" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="0.01 0.09 -0.08" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="0.01 0.095 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="-0.01 0.08 -0.14" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="-0.01 0.085 -0.11" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="-0.01 0.09 -0.08" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="-0.01 0.095 -0.05" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
  </link>
  <link name="panda_link6">
    <collision><origin xyz="0 0 0" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.08 -0.01 0" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.08 0.035 0" rpy="0 0 0"/><geometry><sphere radius="0.052"/></geometry></collision>
  </link>
  <link name="panda_link7">
    <collision><origin xyz="0 0 0.07" rpy="0 0 0"/><geometry><sphere radius="0.05"/></geometry></collision>
    <collision><origin xyz="0.02 0.04 0.08" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="0.04 0.02 0.08" rpy="0 0 0"/><geometry><sphere radius="0.025"/></geometry></collision>
    <collision><origin xyz="0.04 0.06 0.085" rpy="0 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
    <collision><origin xyz="0.06 0.04 0.085" rpy="0 0 0"/><geometry><sphere radius="0.02"/></geometry></collision>
  </link>
  <link name="panda_link8">
  </link>
  <link name="panda_hand">
    <collision><origin xyz="0 0.075 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 0.075 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 0.075 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
    <collision><origin xyz="0 -0.075 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 -0.075 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 -0.075 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
    <collision><origin xyz="0 0.045 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 0.045 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 0.045 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
    <collision><origin xyz="0 -0.045 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 -0.045 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 -0.045 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
    <collision><origin xyz="0 0.015 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 0.015 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 0.015 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
    <collision><origin xyz="0 -0.015 0.01" rpy="0 0 0"/><geometry><sphere radius="0.028"/></geometry></collision>
    <collision><origin xyz="0 -0.015 0.03" rpy="0 0 0"/><geometry><sphere radius="0.026"/></geometry></collision>
    <collision><origin xyz="0 -0.015 0.05" rpy="0 0 0"/><geometry><sphere radius="0.024"/></geometry></collision>
  </link>
  <link name="panda_hand_tcp">
  </link>
  <link name="panda_leftfinger">
    <collision><origin xyz="0 0.015 0.022" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry></collision>
    <collision><origin xyz="0 0.008 0.044" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry></collision>
  </link>
  <link name="panda_rightfinger">
    <collision><origin xyz="0 -0.015 0.022" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry></collision>
    <collision><origin xyz="0 -0.008 0.044" rpy="0 0 0"/><geometry><sphere radius="0.012"/></geometry></collision>
  </link>
  <joint name="panda_joint1" type="revolute">
    <parent link="panda_link0"/>
    <child link="panda_link1"/>
    <origin xyz="0 0 0.333" rpy="0 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint2" type="revolute">
    <parent link="panda_link1"/>
    <child link="panda_link2"/>
    <origin xyz="0 0 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-1.7628" upper="1.7628" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint3" type="revolute">
    <parent link="panda_link2"/>
    <child link="panda_link3"/>
    <origin xyz="0 -0.316 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint4" type="revolute">
    <parent link="panda_link3"/>
    <child link="panda_link4"/>
    <origin xyz="0.0825 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-3.0718" upper="-0.0698" velocity="2.175" effort="87"/>
  </joint>
  <joint name="panda_joint5" type="revolute">
    <parent link="panda_link4"/>
    <child link="panda_link5"/>
    <origin xyz="-0.0825 0.384 0" rpy="-1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint6" type="revolute">
    <parent link="panda_link5"/>
    <child link="panda_link6"/>
    <origin xyz="0 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-0.0175" upper="3.7525" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint7" type="revolute">
    <parent link="panda_link6"/>
    <child link="panda_link7"/>
    <origin xyz="0.088 0 0" rpy="1.5707963267948966 0 0"/>
    <axis xyz="0 0 1"/>
    <limit lower="-2.8973" upper="2.8973" velocity="2.61" effort="12"/>
  </joint>
  <joint name="panda_joint8" type="fixed">
    <parent link="panda_link7"/>
    <child link="panda_link8"/>
    <origin xyz="0 0 0.107" rpy="0 0 0"/>
  </joint>
  <joint name="panda_hand_joint" type="fixed">
    <parent link="panda_link8"/>
    <child link="panda_hand"/>
    <origin xyz="0 0 0" rpy="0 0 -0.7853981633974483"/>
  </joint>
  <joint name="panda_hand_tcp_joint" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_hand_tcp"/>
    <origin xyz="0 0 0.1034" rpy="0 0 0"/>
  </joint>
  <joint name="panda_finger_joint1" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_leftfinger"/>
    <origin xyz="0 0.04 0.0584" rpy="0 0 0"/>
  </joint>
  <joint name="panda_finger_joint2" type="fixed">
    <parent link="panda_hand"/>
    <child link="panda_rightfinger"/>
    <origin xyz="0 -0.04 0.0584" rpy="0 0 0"/>
  </joint>
</robot>
