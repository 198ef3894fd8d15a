<!--
  Claw hammer, 16 oz head (0.45 kg), 0.34 m long, 0.60 kg in total.

  Frames: the body frame of "object" IS the measurement frame (site "measurement"): the centre of
  the handle's butt end, +z along the handle towards the head, +x towards the striking face.
  The centre of mass sits about 0.28 m up the handle, near the head (paper footnote 1).

  Layout follows robosuite's MujocoXMLObject convention (an unnamed outer body holding the
  "object" body and the bottom/top/horizontal_radius sites), so the same file serves raw MuJoCo
  throw scenes (torchcatch.sim.objects.ObjectSpec.body_xml) and robosuite (robosuite_object).
  Every geom carries its mass explicitly; fluidshape="ellipsoid" turns on MuJoCo's per-geom
  aerodynamics (drag, Kutta lift, Magnus) when the scene's option sets density and viscosity.
-->
<mujoco model="hammer">
  <worldbody>
    <body>
      <body name="object">
        <site name="measurement" pos="0 0 0" size="0.006" rgba="1 0 0 1" group="1"/>
        <!-- Hickory handle, 29 mm thick, 0.32 m long; 0.15 kg. -->
        <geom name="handle" type="cylinder" pos="0 0 0.16" size="0.0145 0.16" mass="0.15" group="0"
              rgba="0.72 0.53 0.3 1" fluidshape="ellipsoid"/>
        <!-- Steel head block around the eye: 100 x 25 x 33 mm; 0.32 kg. -->
        <geom name="head" type="box" pos="-0.005 0 0.325" size="0.05 0.0125 0.0165" mass="0.32" group="0"
              rgba="0.35 0.35 0.38 1" fluidshape="ellipsoid"/>
        <!-- Striking face: 29 mm round, 40 mm long, along +x; 0.10 kg. -->
        <geom name="face" type="cylinder" pos="0.065 0 0.325" zaxis="1 0 0" size="0.0145 0.02" mass="0.10"
              group="0" rgba="0.35 0.35 0.38 1" fluidshape="ellipsoid"/>
        <!-- Claw, thinner, towards -x; 0.03 kg. -->
        <geom name="claw" type="box" pos="-0.08 0 0.318" size="0.025 0.008 0.006" mass="0.03" group="0"
              rgba="0.35 0.35 0.38 1" fluidshape="ellipsoid"/>
      </body>
      <site name="bottom_site" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
      <site name="top_site" pos="0 0 0.3415" size="0.005" rgba="0 0 0 0"/>
      <site name="horizontal_radius_site" pos="0.105 0.0145 0" size="0.005" rgba="0 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
