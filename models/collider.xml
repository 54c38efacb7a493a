<!--
Contact parameters shared by everything that collides: agents, obstacles and, with
arena.ground, the floor. Included by arena.xml and agent.xml; geoms take them through
class="collider", so they are set in this one place.

contype/conaffinity bit 0 is the physical layer; reference markers use neither bit.
condim 1 (frictionless): a point mass cannot roll, so tangential friction would only act as an
unmodelled brake between agents. solref is MuJoCo's default, written out because it sets the
overlap the physics tests bound: a critically damped soft contact of time constant 0.02 s, so an
impact at speed v overlaps by up to about v * 0.02 s / e before the bodies separate or rest.
How two geoms' parameters mix is the compiler's default rule (the mean): it is named neither
here nor in <option>, because MuJoCo 4.1 moved it from the geom (solmix) to the option, and
neither spelling loads on both 4.0 and 4.1.
-->
<mujoco>
  <default>
    <default class="collider">
      <geom contype="1" conaffinity="1" condim="1" solref="0.02 1"/>
    </default>
  </default>
</mujoco>
