<!--
  Tactile hand of gexplore (van Hoof, Tanneberg & Peters 2017, Sec. 3.7).

  A hand pointing down (palm above, fingers hanging along -z) holds a 50 g box
  between a thumb on the -x side and an index and a middle finger on the +x side
  (y = +0.02 and y = -0.02). Every finger is a planar chain in its x-z plane:
    proximal hinge  (motor, torque from the 100 Hz PD loop in env.py, which also
                     clips it to HandPhysics.torque_limit; no ctrlrange here)
    proximal link   capsule, 50 mm
    distal hinge    passive, spring to springref 0.4 rad (a compliant finger pad)
    distal link     capsule, 35 mm
    tip             sphere, radius 10 mm (carries the 18 tactile elements)
  A positive joint angle closes the finger towards the block, for all fingers
  (the thumb's axes point along -y to mirror the others).

  Collisions: every geom has contype = conaffinity = 0; the only contacts are the
  three explicit pairs tip-vs-block below (sphere-box: one contact slot each,
  condim 4 for a small torsional friction that stands for the area of a soft pad:
  without it a two-finger pinch pivots about the line through its two points).
  No floor: a dropped block falls freely and is flagged by the env.
  Joint limits are not modelled (they would add solver rows): the env clips the
  PD targets to the documented range instead.

  Solver settings measured stable for this kind of model in MJX: implicitfast,
  elliptic cone, 10 iterations, 8 line-search iterations, 2 ms. impratio 10 makes
  friction stiff relative to the normal force (with the default 1 the block creeps
  and turns out of a two-finger pinch within a second).
-->
<mujoco model="tactile_hand">
  <compiler angle="radian" autolimits="true"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic"
          iterations="10" ls_iterations="8" impratio="10" gravity="0 0 -9.81"/>

  <default>
    <geom contype="0" conaffinity="0" density="1000" rgba="0.75 0.7 0.65 1"/>
    <joint type="hinge" axis="0 1 0"/>
    <default class="proximal">
      <joint armature="0.002" damping="0.005"/>
    </default>
    <default class="distal">
      <joint armature="0.0002" stiffness="1.0" damping="0.02" springref="0.4"/>
    </default>
    <default class="link">
      <geom type="capsule" size="0.008"/>
    </default>
    <default class="tip">
      <geom type="sphere" size="0.01" rgba="0.3 0.3 0.35 1"/>
    </default>
    <motor ctrllimited="false" gear="1"/>
  </default>

  <worldbody>
    <light pos="0 -0.4 0.6" dir="0 0.5 -0.8"/>
    <geom name="palm" type="box" size="0.095 0.045 0.01" pos="0 0 0.21" rgba="0.5 0.5 0.55 1"/>

    <body name="thumb_proximal" pos="-0.071 0 0.2">
      <joint name="thumb_proximal" class="proximal" axis="0 -1 0"/>
      <geom class="link" fromto="0 0 0 0 0 -0.05"/>
      <body name="thumb_distal" pos="0 0 -0.05">
        <joint name="thumb_distal" class="distal" axis="0 -1 0"/>
        <geom class="link" fromto="0 0 0 0 0 -0.035"/>
        <geom name="thumb_tip" class="tip" pos="0 0 -0.035"/>
      </body>
    </body>

    <body name="index_proximal" pos="0.071 0.02 0.2">
      <joint name="index_proximal" class="proximal"/>
      <geom class="link" fromto="0 0 0 0 0 -0.05"/>
      <body name="index_distal" pos="0 0 -0.05">
        <joint name="index_distal" class="distal"/>
        <geom class="link" fromto="0 0 0 0 0 -0.035"/>
        <geom name="index_tip" class="tip" pos="0 0 -0.035"/>
      </body>
    </body>

    <body name="middle_proximal" pos="0.071 -0.02 0.2">
      <joint name="middle_proximal" class="proximal"/>
      <geom class="link" fromto="0 0 0 0 0 -0.05"/>
      <body name="middle_distal" pos="0 0 -0.05">
        <joint name="middle_distal" class="distal"/>
        <geom class="link" fromto="0 0 0 0 0 -0.035"/>
        <geom name="middle_tip" class="tip" pos="0 0 -0.035"/>
      </body>
    </body>

    <body name="block" pos="0 0 0.127">
      <freejoint name="block"/>
      <geom name="block" type="box" size="0.02 0.03 0.02" mass="0.05" rgba="0.85 0.45 0.2 1"/>
    </body>
  </worldbody>

  <contact>
    <pair name="thumb_block" geom1="thumb_tip" geom2="block" condim="4" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="index_block" geom1="index_tip" geom2="block" condim="4" friction="1 1 0.005 0.0001 0.0001"/>
    <pair name="middle_block" geom1="middle_tip" geom2="block" condim="4" friction="1 1 0.005 0.0001 0.0001"/>
  </contact>

  <actuator>
    <motor name="thumb" joint="thumb_proximal"/>
    <motor name="index" joint="index_proximal"/>
    <motor name="middle" joint="middle_proximal"/>
  </actuator>
</mujoco>
