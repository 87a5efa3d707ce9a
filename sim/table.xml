<!-- The table of every dexbot scene: a 0.6 x 0.6 m board whose top face is the plane z = 0.

dexbot.sim.scene.build_scene attaches this file to the hand's scene (table=True). Its geom is
the scene's only environment surface: tasks place their environment contacts on its top face
(dexbot.sim.task_physics), and a task's environment friction replaces its friction (priority 2).
Friction here is MuJoCo's default (1, 0.005, 0.0001), combined with a geom's by the larger value.
The checker texture (2 cm squares) is for the eye: it shows an object sliding in the frames. -->
<mujoco model="dexbot_table">
  <asset>
    <texture name="checker" type="2d" builtin="checker" width="300" height="300"
             rgb1="0.58 0.48 0.38" rgb2="0.50 0.40 0.31"/>
    <material name="wood" texture="checker" texrepeat="15 15" reflectance="0.05"/>
  </asset>
  <worldbody>
    <geom name="table" type="box" size="0.30 0.30 0.02" pos="0 0 -0.02" material="wood"/>
  </worldbody>
</mujoco>
