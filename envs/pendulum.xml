<!--
  Torque-driven pendulum of Sec. 3.3 / 3.5 (van Hoof, Tanneberg & Peters 2017).

  A point mass m = 10 kg at l = 0.5 m from a hinge about the y axis; qpos = 0 is
  upright (the mass at +z), so gravity exerts + m g l sin(qpos) on the hinge and
  upright is unstable. Joint damping 0.36 N m s is the paper's friction 0.36 xdot.

  envs/pendulum.py loads this file and then writes the configured mass, length,
  friction, gravity and time step into the model, so these values are defaults only.

  Integration: explicit-velocity (semi-implicit) Euler with eulerdamp disabled, so
  that damping enters qacc explicitly and one step is
      qvel' = qvel + h * qacc,  qpos' = qpos + h * qvel',
  the same update as the analytic backend. MuJoCo's default (eulerdamp enabled)
  integrates damping implicitly and does not match it.

  The tiny inertia about the centre of mass (1e-6 kg m^2) only keeps the model valid
  (MuJoCo requires positive inertia); the analytic backend adds the same value to
  m l^2.
-->
<mujoco model="pendulum">
  <compiler angle="radian" inertiafromgeom="false"/>
  <option timestep="0.05" gravity="0 0 -9.81" integrator="Euler">
    <flag eulerdamp="disable" contact="disable"/>
  </option>
  <worldbody>
    <body name="pole">
      <joint name="hinge" type="hinge" axis="0 1 0" damping="0.36"/>
      <inertial pos="0 0 0.5" mass="10" diaginertia="1e-6 1e-6 1e-6"/>
      <geom name="rod" type="capsule" fromto="0 0 0 0 0 0.5" size="0.02"
            contype="0" conaffinity="0"/>
    </body>
  </worldbody>
  <actuator>
    <motor name="torque" joint="hinge" gear="1" ctrllimited="false"/>
  </actuator>
</mujoco>
