<!-- The static part of every uavmj world: units km, s, unit mass; no gravity, no contacts
     (collisions are the analytic circle and boundary tests of uavmj.physics).
     uavmj.world adds the arena geometry, obstacles, UAVs, lidar and actuators from the config. -->
<mujoco model="uavmj_arena">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.05" gravity="0 0 0" integrator="implicitfast">
    <flag contact="disable" gravity="disable"/>
  </option>
  <visual>
    <global offwidth="1920" offheight="1440" fovy="45"/>
    <quality shadowsize="0" offsamples="4"/>
    <headlight ambient="0.5 0.5 0.5" diffuse="0.5 0.5 0.5" specular="0 0 0"/>
    <map znear="0.01" zfar="50"/>
  </visual>
  <asset>
    <texture name="grid_texture" type="2d" builtin="checker" rgb1="0.93 0.94 0.92"
             rgb2="0.88 0.90 0.87" width="512" height="512"/>
    <material name="ground_material" texture="grid_texture" texrepeat="10 8" reflectance="0"/>
    <material name="wall_material" rgba="0.35 0.35 0.38 1"/>
    <material name="obstacle_material" rgba="0.12 0.12 0.12 1"/>
    <material name="target_material" rgba="1.0 0.55 0.55 0.45"/>
    <material name="attacker_material" rgba="0.10 0.35 0.95 1"/>
    <material name="defender_material" rgba="0.90 0.12 0.10 1"/>
    <material name="hull_material" rgba="0.5 0.5 0.5 1"/>
  </asset>
  <worldbody>
    <light name="sun" directional="true" castshadow="false" pos="0 0 50" dir="0 0 -1"
           diffuse="0.6 0.6 0.6"/>
  </worldbody>
</mujoco>
