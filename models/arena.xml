<!--
The MASCOT arena: floor, lights, cameras and physics options. mascot_mj.scene adds the agents,
obstacles and reference markers, sets the timestep from the scenario and frames both cameras on
the scene.
-->
<mujoco model="arena">
  <compiler angle="radian"/>
  <include file="collider.xml"/>

  <!-- The double integrator has no gravity. Euler is MuJoCo's semi-implicit Euler, the scheme
       the optimiser's dynamics reproduce exactly. -->
  <option timestep="0.01" integrator="Euler" gravity="0 0 0"/>

  <visual>
    <global offwidth="1920" offheight="1080"/>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.3 0.3 0.3" specular="0.05 0.05 0.05"/>
  </visual>

  <asset>
    <texture name="grid" type="2d" builtin="checker" width="512" height="512"
             rgb1="0.8 0.8 0.8" rgb2="0.72 0.72 0.72" mark="edge" markrgb="0.6 0.6 0.6"/>
    <material name="grid" texture="grid" texrepeat="2 2" texuniform="true" reflectance="0"/>
  </asset>

  <worldbody>
    <light name="sun" pos="0 0 10" dir="0 0 -1" directional="true" diffuse="0.45 0.45 0.45"
           specular="0.1 0.1 0.1"/>
    <!-- Visual only (no contact bits) unless arena.ground gives it the collider's bits: agents
         move in a plane or in free space, never on it. -->
    <geom name="floor" class="collider" type="plane" size="0 0 0.05" material="grid" contype="0"
          conaffinity="0"/>
    <camera name="top" pos="0 0 8" xyaxes="1 0 0 0 1 0"/>
    <camera name="perspective" pos="0 -6 6" xyaxes="1 0 0 0 0.7071 0.7071"/>
  </worldbody>
</mujoco>
