<!--
  Empty 1 L PET bottle, 33 g (paper, section III-B): 80 mm diameter, 0.303 m tall with its cap.

  Frames: the body frame of "object" IS the measurement frame (site "measurement"): the centre of
  the bottle's base, +z along the bottle axis towards the cap. The centre of mass is about 0.15 m
  above the base (paper footnote 1).

  The walls are thin shells (geom shellinertia), so the inertia is that of a hollow bottle, not of
  a solid cylinder. At 33 g and 160 cm^2 side-on area, drag is comparable to gravity at throw
  speeds (terminal velocity about 7 m/s): the empty bottle flies far off a parabola.
  Keep the geoms identical to water_bottle.xml (a test checks this).
-->
<mujoco model="bottle">
  <worldbody>
    <body>
      <body name="object">
        <site name="measurement" pos="0 0 0" size="0.006" rgba="1 0 0 1" group="1"/>
        <!-- PET wall and base: 80 mm diameter, 0.20 m tall; a thin shell (shellinertia) of 22 g. -->
        <geom name="wall" type="cylinder" pos="0 0 0.1" size="0.04 0.1" mass="0.022" shellinertia="true"
              group="0" rgba="0.7 0.85 1 0.4" fluidshape="ellipsoid"/>
        <!-- Shoulder: upper half of a 25 mm-tall ellipsoid cap, shell of 4 g. It lies in the wake of
             the wall for the fluid model, so it has no fluid forces of its own. -->
        <geom name="shoulder" type="ellipsoid" pos="0 0 0.2" size="0.04 0.04 0.025" mass="0.004"
              shellinertia="true" group="0" rgba="0.7 0.85 1 0.4"/>
        <!-- Neck: 27 mm diameter, 60 mm long (the graspable part), shell of 3 g. -->
        <geom name="neck" type="cylinder" pos="0 0 0.255" size="0.0135 0.03" mass="0.003" shellinertia="true"
              group="0" rgba="0.7 0.85 1 0.4" fluidshape="ellipsoid"/>
        <!-- Screw cap: 30 mm diameter, 18 mm tall, solid HDPE of 4 g. -->
        <geom name="cap" type="cylinder" pos="0 0 0.294" size="0.015 0.009" mass="0.004" group="0"
              rgba="0.1 0.3 0.9 1"/>
      </body>
      <site name="bottom_site" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
      <site name="top_site" pos="0 0 0.303" size="0.005" rgba="0 0 0 0"/>
      <site name="horizontal_radius_site" pos="0.04 0.04 0" size="0.005" rgba="0 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
