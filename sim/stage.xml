<!-- Lights and cameras of every dexbot scene (no physics: nothing here collides or has mass).

dexbot.sim.scene.build_scene attaches this file to the hand's scene and takes its headlight.
Cameras look at the workspace above the table's centre (the default hand root is at z = 0.10 m):
front (from -y), side (from +x) and top; `dexbot view` and MuJoCo's viewer list them by name.
Lights cast no shadows (offscreen rendering with OSMesa stays fast). -->
<mujoco model="dexbot_stage">
  <visual>
    <headlight ambient="0.3 0.3 0.3" diffuse="0.5 0.5 0.5" specular="0.1 0.1 0.1"/>
  </visual>
  <worldbody>
    <light name="key" directional="true" castshadow="false" pos="0.4 -0.4 0.8"
           dir="-0.4 0.4 -0.8" diffuse="0.45 0.45 0.45" specular="0.15 0.15 0.15"/>
    <light name="fill" directional="true" castshadow="false" pos="-0.4 0.3 0.5"
           dir="0.4 -0.3 -0.5" diffuse="0.2 0.2 0.2" specular="0 0 0"/>
    <camera name="front" pos="0 -0.45 0.30" xyaxes="1 0 0 0 0.25 0.45" fovy="45"/>
    <camera name="side" pos="0.45 0 0.30" xyaxes="0 1 0 -0.25 0 0.45" fovy="45"/>
    <camera name="top" pos="0 0 0.60" xyaxes="1 0 0 0 1 0" fovy="45"/>
  </worldbody>
</mujoco>
