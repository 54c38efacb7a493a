<!--
One MASCOT agent: a point mass (double integrator) with one slide joint and one motor per axis.

mascot_mj.physics.scene copies this body (every attribute of it, its joints, its one geom) and
these motors once per agent, drops the z joint and motor in a planar scene, and sets the mass,
radius, start position, gear and control range from the scenario; the values below are
placeholders. Joint damping, armature and frictionloss are 0 so that qacc = qfrc / mass
exactly, as the optimiser's dynamics assume.
-->
<mujoco model="agent">
  <compiler angle="radian"/>
  <include file="collider.xml"/>

  <worldbody>
    <body name="body">
      <!-- Explicit inertia so that the mass does not depend on the geom's size. Only translation
           is free, so the rotational inertia never enters the dynamics. -->
      <inertial pos="0 0 0" mass="1" diaginertia="1e-3 1e-3 1e-3"/>
      <joint name="x" type="slide" axis="1 0 0" damping="0" armature="0" frictionloss="0"/>
      <joint name="y" type="slide" axis="0 1 0" damping="0" armature="0" frictionloss="0"/>
      <joint name="z" type="slide" axis="0 0 1" damping="0" armature="0" frictionloss="0"/>
      <!-- Contact parameters: the collider class (collider.xml). group 1: agents; obstacles
           are group 0, the group obstacle-sensing rays see. -->
      <geom name="sphere" class="collider" type="sphere" size="0.05" rgba="0.15 0.4 0.85 1"
            group="1"/>
    </body>
  </worldbody>

  <actuator>
    <motor name="x" joint="x" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="y" joint="y" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
    <motor name="z" joint="z" gear="1" ctrllimited="true" ctrlrange="-1 1"/>
  </actuator>
</mujoco>
