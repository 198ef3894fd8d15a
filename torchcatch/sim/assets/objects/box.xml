<!--
  Empty cardboard box, 0.20 x 0.15 x 0.08 m (a shoe-box-sized mailing box), single-wall corrugated
  board of about 0.55 kg/m^2 over its 0.116 m^2 of surface: 0.064 kg.

  It is small enough for the torchcatch hand to hold across its 8 cm thickness near an end: palm on
  the 0.15 x 0.08 m end face, fingers over one large face, thumb on the other (the graspable
  part in torchcatch/sim/objects.py). The earlier 0.30 x 0.20 x 0.15 m box could not be held at
  any of its edges by a hand with a 9 cm palm.

  Frames: the body frame of "object" IS the measurement frame (site "measurement"): a bottom
  corner of the box, axes along its edges (x the 0.20 m edge, y the 0.15 m edge, z up). The centre
  of mass is the box centre, 0.13 m from the measurement frame (paper footnote 1).

  The board is a thin shell (shellinertia). MuJoCo's fluid model sees the box as its inscribed
  ellipsoid, whose projected area is pi/4 of a face; the blunt-drag coefficient is raised from
  0.5 to 0.65 so that face-on drag matches a flat face (Cd about 1.05).
-->
<mujoco model="box">
  <worldbody>
    <body>
      <body name="object">
        <site name="measurement" pos="0 0 0" size="0.006" rgba="1 0 0 1" group="1"/>
        <geom name="shell" type="box" pos="0.1 0.075 0.04" size="0.1 0.075 0.04" mass="0.064" shellinertia="true"
              group="0" rgba="0.76 0.6 0.42 1" fluidshape="ellipsoid" fluidcoef="0.65 0.25 1.5 1.0 1.0"/>
      </body>
      <site name="bottom_site" pos="0.1 0.075 0" size="0.005" rgba="0 0 0 0"/>
      <site name="top_site" pos="0.1 0.075 0.08" size="0.005" rgba="0 0 0 0"/>
      <site name="horizontal_radius_site" pos="0.2 0.15 0" size="0.005" rgba="0 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
