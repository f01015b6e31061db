<!--
  jamrl/Reacher-v0: a MuJoCo stand-in for Unity ML-Agents' Reacher.

  A two-link arm hangs from a fixed shoulder at the origin. The shoulder and the
  elbow are each a pair of hinges (yaw about the parent's z axis, then pitch
  about the new y axis), so the arm has 4 rotational degrees of freedom, each
  driven by a torque motor with ctrl in [-1, 1]. Gravity is off and the joints
  are heavily damped, so a constant torque settles to a constant joint speed
  within a few control steps: coarse (discrete) torques are enough to steer.
  The goal is a mocap sphere moved kinematically by the environment; no geom
  collides with anything.
-->
<mujoco model="jamrl_reacher">
  <compiler angle="degree" autolimits="true"/>
  <option timestep="0.02" integrator="implicitfast" gravity="0 0 0">
    <flag contact="disable"/>
  </option>

  <visual>
    <global offwidth="256" offheight="256"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6" specular="0.1 0.1 0.1"/>
    <quality shadowsize="1024"/>
  </visual>

  <default>
    <joint type="hinge" damping="4" armature="0.02"/>
    <geom contype="0" conaffinity="0" density="0"/>
    <motor ctrlrange="-1 1" gear="2"/>
  </default>

  <asset>
    <texture name="sky" type="skybox" builtin="gradient" rgb1="0.45 0.55 0.7" rgb2="0.1 0.12 0.16"
             width="64" height="64"/>
    <texture name="grid" type="2d" builtin="checker" rgb1="0.22 0.24 0.28"
             rgb2="0.28 0.30 0.34" width="256" height="256"/>
    <material name="grid" texture="grid" texrepeat="6 6"/>
    <material name="arm" rgba="0.85 0.55 0.15 1"/>
    <material name="goal" rgba="0.15 0.85 0.25 0.55"/>
  </asset>

  <worldbody>
    <light name="top" pos="0 0 3" dir="0 0 -1" diffuse="0.6 0.6 0.6"/>
    <geom name="floor" type="plane" pos="0 0 -1.05" size="1.5 1.5 0.05" material="grid"/>
    <geom name="pedestal" type="cylinder" fromto="0 0 -1.05 0 0 -0.06" size="0.04"
          rgba="0.5 0.5 0.55 1"/>
    <geom name="shoulder" type="sphere" size="0.055" rgba="0.5 0.5 0.55 1"/>
    <camera name="fixed" pos="1.2 -1.2 1.2" xyaxes="1 1 0 -1 1 2" fovy="45"/>

    <body name="link1">
      <joint name="shoulder_yaw" axis="0 0 1"/>
      <joint name="shoulder_pitch" axis="0 1 0" range="-135 135"/>
      <geom name="link1" type="capsule" fromto="0 0 0 0.5 0 0" size="0.035" mass="0.5"
            material="arm"/>
      <body name="link2" pos="0.5 0 0">
        <joint name="elbow_yaw" axis="0 0 1" range="-150 150"/>
        <joint name="elbow_pitch" axis="0 1 0" range="-150 150"/>
        <geom name="elbow" type="sphere" size="0.045" material="arm"/>
        <geom name="link2" type="capsule" fromto="0 0 0 0.5 0 0" size="0.03" mass="0.5"
              material="arm"/>
        <site name="hand" pos="0.5 0 0" size="0.04" rgba="0.9 0.2 0.2 1"/>
      </body>
    </body>

    <body name="goal" mocap="true" pos="0.6 0 0">
      <geom name="goal" type="sphere" size="0.1" material="goal"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="shoulder_yaw" joint="shoulder_yaw"/>
    <motor name="shoulder_pitch" joint="shoulder_pitch"/>
    <motor name="elbow_yaw" joint="elbow_yaw"/>
    <motor name="elbow_pitch" joint="elbow_pitch"/>
  </actuator>

  <!-- sensordata layout (29): link1 pos, quat, linvel, angvel; link2 the same; hand pos -->
  <sensor>
    <framepos name="link1_pos" objtype="body" objname="link1"/>
    <framequat name="link1_quat" objtype="xbody" objname="link1"/>
    <framelinvel name="link1_linvel" objtype="body" objname="link1"/>
    <frameangvel name="link1_angvel" objtype="body" objname="link1"/>
    <framepos name="link2_pos" objtype="body" objname="link2"/>
    <framequat name="link2_quat" objtype="xbody" objname="link2"/>
    <framelinvel name="link2_linvel" objtype="body" objname="link2"/>
    <frameangvel name="link2_angvel" objtype="body" objname="link2"/>
    <framepos name="hand_pos" objtype="site" objname="hand"/>
  </sensor>
</mujoco>
