<!--
  The 33 g bottle of bottle.xml with 100 g of water inside (paper, section III-B): 133 g in total.

  Frames: as bottle.xml; the measurement frame is the centre of the base, on the bottle body.

  Water model: a 100 g lumped mass in its own body, on three slide joints (x, y along the
  bottle's cross-section, z along its axis) relative to the bottle. Joint limits keep it inside
  the bottle (axially from 15 mm above the base to the shoulder; radially +-25 mm, whose corner
  at 35 mm stays inside the 39 mm inner radius); joint damping stands for the viscous losses of
  sloshing (time constant m / c = 0.1 / 0.4 = 0.25 s), and soft limits (solreflimit time constant
  40 ms) for water that splashes against an end over tens of milliseconds rather than bouncing
  like a rigid ball. In flight the water is thrown to the ends
  of the bottle by the spin (10 rad/s gives about 8 m/s^2 at 8 cm) and by drag deceleration,
  so the mass distribution, the centre of mass and the inertia change during the flight, as
  the paper stresses. Slide joints were chosen over a ball-joint pendulum because the water
  moves along the bottle axis, which a pendulum of fixed length cannot do. The water has no
  contacts (contype 0) and no fluid forces: it is inside the bottle.
  Keep the bottle geoms identical to bottle.xml (a test checks this).
-->
<mujoco model="water_bottle">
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
        <!-- Rest position: the middle of the bottle's cylindrical part. -->
        <body name="water" pos="0 0 0.1">
          <joint name="water_x" type="slide" axis="1 0 0" range="-0.025 0.025" damping="0.4" solreflimit="0.04 1"/>
          <joint name="water_y" type="slide" axis="0 1 0" range="-0.025 0.025" damping="0.4" solreflimit="0.04 1"/>
          <joint name="water_z" type="slide" axis="0 0 1" range="-0.085 0.085" damping="0.4" solreflimit="0.04 1"/>
          <!-- 100 g lumped water. Water barely spins with the bottle (low viscosity), so its own
               rotational inertia is kept small: 1e-5 kg m^2, a tenth of a rigid 100 g sphere. -->
          <inertial pos="0 0 0" mass="0.1" diaginertia="1e-5 1e-5 1e-5"/>
          <geom name="water" type="sphere" size="0.02" contype="0" conaffinity="0" mass="0" group="1"
                rgba="0.2 0.4 1 0.8"/>
        </body>
      </body>
      <site name="bottom_site" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
      <site name="top_site" pos="0 0 0.303" size="0.005" rgba="0 0 0 0"/>
      <site name="horizontal_radius_site" pos="0.04 0.04 0" size="0.005" rgba="0 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
