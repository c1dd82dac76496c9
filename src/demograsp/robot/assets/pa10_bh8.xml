<!--
  Mitsubishi PA10-6C arm + Barrett BH8-280 hand on a pedestal beside the demonstration table.
  Written for demograsp from published kinematics (sources: README.md in this folder).
  Frame `robot` = world: origin at the PA10 base (on the pedestal top, level with the table top),
  x toward the demonstrator, y left, z up, metres, radians (compiler angle="radian").
  Collision: robot geoms contype=2 conaffinity=1, world geoms contype=1 conaffinity=3, so the
  robot never collides with itself but touches the table, the objects and the floor.
  Objects are added at load time by demograsp.robot.arm.scene_xml() from demograsp.scene.
-->
<mujoco model="pa10_bh8">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <size memory="20M"/>

  <visual>
    <global offwidth="1280" offheight="960"/>
    <quality shadowsize="0"/>
    <headlight ambient="0.45 0.45 0.45" diffuse="0.6 0.6 0.6"/>
  </visual>

  <default>
    <default class="robot">
      <geom contype="2" conaffinity="1" condim="4" friction="1.0 0.01 0.0001" rgba="0.92 0.92 0.90 1"/>
      <joint damping="2.0" armature="0.05"/>
      <position dampratio="1"/>
      <default class="finger">
        <geom rgba="0.25 0.25 0.28 1" friction="1.2 0.01 0.0001" solref="0.004 1"/>
        <joint damping="0.02" armature="0.0005"/>
      </default>
    </default>
    <default class="world">
      <geom contype="1" conaffinity="3" condim="4"/>
    </default>
  </default>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="256" height="256" rgb1="0.55 0.55 0.58" rgb2="0.48 0.48 0.5"/>
    <material name="floor" texture="grid" texrepeat="8 8"/>
    <material name="wood" rgba="0.62 0.45 0.28 1"/>
    <material name="pa10" rgba="0.93 0.93 0.90 1"/>
    <material name="joint" rgba="0.25 0.35 0.6 1"/>
  </asset>

  <worldbody>
    <light name="key" pos="0.6 -0.8 1.6" dir="0 0.5 -1" diffuse="0.5 0.5 0.5" castshadow="false"/>
    <geom name="floor" class="world" type="plane" pos="0 0 -0.75" size="3 3 0.05" material="floor"/>
    <!-- table: top at z = 0, centre (0.55, 0), 0.80 x 1.00 (scene.TABLE_*) -->
    <geom name="table" class="world" type="box" pos="0.55 0 -0.02" size="0.40 0.50 0.02" material="wood" friction="0.8 0.005 0.0001"/>
    <geom name="table_leg1" class="world" type="box" pos="0.20 0.45 -0.395" size="0.025 0.025 0.355" material="wood"/>
    <geom name="table_leg2" class="world" type="box" pos="0.20 -0.45 -0.395" size="0.025 0.025 0.355" material="wood"/>
    <geom name="table_leg3" class="world" type="box" pos="0.90 0.45 -0.395" size="0.025 0.025 0.355" material="wood"/>
    <geom name="table_leg4" class="world" type="box" pos="0.90 -0.45 -0.395" size="0.025 0.025 0.355" material="wood"/>
    <!-- pedestal under the PA10 base (the base sits at table height); 0.09 m short of the table edge -->
    <geom name="pedestal" class="world" type="box" pos="-0.04 0 -0.375" size="0.10 0.10 0.375" rgba="0.3 0.3 0.32 1"/>
    <camera name="overview" pos="1.45 -1.05 0.75" xyaxes="0.6 0.8 0 -0.3 0.22 0.93"/>
    <camera name="side" pos="0.58 -0.75 0.42" xyaxes="1 0 0 0 0.5 1"/>

    <!-- ===================== PA10-6C ===================== -->
    <body name="pa10_base" childclass="robot">
      <geom name="base_housing" type="cylinder" pos="0 0 0.05" size="0.09 0.05" material="pa10" mass="6"/>
      <body name="s1_link" gravcomp="1">
        <joint name="S1" axis="0 0 1" range="-3.089 3.089"/>
        <geom name="s1_column" type="cylinder" pos="0 0 0.2" size="0.075 0.1" material="pa10" mass="6"/>
        <body name="s2_link" pos="0 0 0.317" gravcomp="1">
          <joint name="S2" axis="0 1 0" range="-1.641 1.641"/>
          <geom name="s2_hub" type="cylinder" size="0.07 0.075" euler="1.5708 0 0" material="joint" mass="2"/>
          <geom name="upper_arm" type="capsule" fromto="0 0 0.05 0 0 0.40" size="0.055" material="pa10" mass="6"/>
          <body name="e1_link" pos="0 0 0.45" gravcomp="1">
            <joint name="E1" axis="0 1 0" range="-2.391 2.391"/>
            <geom name="e1_hub" type="cylinder" size="0.06 0.065" euler="1.5708 0 0" material="joint" mass="2"/>
            <body name="e2_link" gravcomp="1">
              <joint name="E2" axis="0 0 1" range="-4.451 4.451"/>
              <geom name="forearm" type="capsule" fromto="0 0 0.05 0 0 0.43" size="0.045" material="pa10" mass="3.5"/>
              <body name="w1_link" pos="0 0 0.48" gravcomp="1">
                <joint name="W1" axis="0 1 0" range="-2.880 2.880"/>
                <geom name="w1_hub" type="cylinder" size="0.045 0.05" euler="1.5708 0 0" material="joint" mass="1.5"/>
                <body name="w2_link" gravcomp="1">
                  <joint name="W2" axis="0 0 1" range="-4.451 4.451"/>
                  <geom name="flange" type="cylinder" pos="0 0 0.055" size="0.04 0.015" material="pa10" mass="0.5"/>
                  <site name="flange" pos="0 0 0.07" size="0.006"/>

                  <!-- ===================== Barrett BH8-280 ===================== -->
                  <!-- hand base frame = URDF bh_base_link, mounted on the flange -->
                  <body name="bh_palm" pos="0 0 0.07" gravcomp="1">
                    <geom name="palm" type="cylinder" pos="0 0 0.033" size="0.045 0.033" rgba="0.2 0.2 0.22 1" mass="0.6"/>
                    <!-- palm frame (the grasp's tool frame): centre of the knuckle plane, z = palm normal,
                         +y toward fingers 1 and 2 at spread 0, finger 3 on -y -->
                    <site name="palm" pos="0 0 0.0754" size="0.006" rgba="1 0 0 1"/>

                    <!-- finger 3 (fixed, no spread); knuckle at (0, -0.05, 0.0754) -->
                    <body name="f3_prox" pos="0 -0.05 0.0754" childclass="finger" gravcomp="1">
                      <joint name="F3_prox" axis="-1 0 0" range="0 2.44"/>
                      <geom name="f3_prox" type="box" pos="0 0 0.035" size="0.0125 0.008 0.035" mass="0.08"/>
                      <body name="f3_dist" pos="0 0.003 0.069936" gravcomp="1">
                        <joint name="F3_dist" axis="-1 0 0" range="0 0.84"/>
                        <geom name="f3_dist" type="box" pos="0 0 0.025" size="0.011 0.007 0.025" mass="0.05"/>
                        <site name="f3_tip" pos="0 0 0.05" size="0.004"/>
                      </body>
                    </body>

                    <!-- finger 1: spread pivot at (+0.025, 0, 0.0415), spread rotates about -z -->
                    <body name="f1_knuckle" pos="0.025 0 0.0415" euler="0 0 3.14159265" childclass="finger" gravcomp="1">
                      <joint name="F1_spread" axis="0 0 -1" range="0 3.1416"/>
                      <geom name="f1_knuckle" type="box" pos="0 -0.03 0.018" size="0.013 0.03 0.012" mass="0.05"/>
                      <body name="f1_prox" pos="0 -0.05 0.0339" gravcomp="1">
                        <joint name="F1_prox" axis="-1 0 0" range="0 2.44"/>
                        <geom name="f1_prox" type="box" pos="0 0 0.035" size="0.0125 0.008 0.035" mass="0.08"/>
                        <body name="f1_dist" pos="0 0.003 0.069936" gravcomp="1">
                          <joint name="F1_dist" axis="-1 0 0" range="0 0.84"/>
                          <geom name="f1_dist" type="box" pos="0 0 0.025" size="0.011 0.007 0.025" mass="0.05"/>
                          <site name="f1_tip" pos="0 0 0.05" size="0.004"/>
                        </body>
                      </body>
                    </body>

                    <!-- finger 2: spread pivot at (-0.025, 0, 0.0415), spread rotates about +z -->
                    <body name="f2_knuckle" pos="-0.025 0 0.0415" euler="0 0 3.14159265" childclass="finger" gravcomp="1">
                      <joint name="F2_spread" axis="0 0 1" range="0 3.1416"/>
                      <geom name="f2_knuckle" type="box" pos="0 -0.03 0.018" size="0.013 0.03 0.012" mass="0.05"/>
                      <body name="f2_prox" pos="0 -0.05 0.0339" gravcomp="1">
                        <joint name="F2_prox" axis="-1 0 0" range="0 2.44"/>
                        <geom name="f2_prox" type="box" pos="0 0 0.035" size="0.0125 0.008 0.035" mass="0.08"/>
                        <body name="f2_dist" pos="0 0.003 0.069936" gravcomp="1">
                          <joint name="F2_dist" axis="-1 0 0" range="0 0.84"/>
                          <geom name="f2_dist" type="box" pos="0 0 0.025" size="0.011 0.007 0.025" mass="0.05"/>
                          <site name="f2_tip" pos="0 0 0.05" size="0.004"/>
                        </body>
                      </body>
                    </body>
                  </body>
                </body>
              </body>
            </body>
          </body>
        </body>
      </body>
    </body>
    <!--OBJECTS-->
  </worldbody>

  <actuator>
    <!-- PA10 joint servos: position control, torque-limited (forcerange, N m) -->
    <position name="S1" joint="S1" class="robot" kp="3000" forcerange="-232 232"/>
    <position name="S2" joint="S2" class="robot" kp="3000" forcerange="-232 232"/>
    <position name="E1" joint="E1" class="robot" kp="2000" forcerange="-100 100"/>
    <position name="E2" joint="E2" class="robot" kp="400" forcerange="-15 15"/>
    <position name="W1" joint="W1" class="robot" kp="400" forcerange="-15 15"/>
    <position name="W2" joint="W2" class="robot" kp="200" forcerange="-15 15"/>
    <!-- BH8: spread (fingers 1 and 2 together) and each finger's proximal and distal joint.
         Closing drives a target far past contact, so the finger presses with its torque limit;
         the distal target follows the proximal one (x 0.344, the BH8 coupling ratio 0.84 / 2.44)
         and keeps closing when the proximal link is blocked, like the BH8's breakaway clutch. -->
    <position name="F1_spread" joint="F1_spread" class="robot" kp="20" forcerange="-3 3"/>
    <position name="F2_spread" joint="F2_spread" class="robot" kp="20" forcerange="-3 3"/>
    <position name="F1_prox" joint="F1_prox" class="finger" kp="8" forcerange="-1.5 1.5"/>
    <position name="F1_dist" joint="F1_dist" class="finger" kp="3" forcerange="-0.5 0.5"/>
    <position name="F2_prox" joint="F2_prox" class="finger" kp="8" forcerange="-1.5 1.5"/>
    <position name="F2_dist" joint="F2_dist" class="finger" kp="3" forcerange="-0.5 0.5"/>
    <position name="F3_prox" joint="F3_prox" class="finger" kp="8" forcerange="-1.5 1.5"/>
    <position name="F3_dist" joint="F3_dist" class="finger" kp="3" forcerange="-0.5 0.5"/>
  </actuator>
</mujoco>
