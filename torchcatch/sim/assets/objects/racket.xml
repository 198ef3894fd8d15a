<!--
  Tennis racket: 0.685 m long, 0.298 kg strung, head 0.30 x 0.25 m (about 100 sq in), balance
  point 0.33 m from the butt (a typical 300 g frame).

  Frames: the body frame of "object" IS the measurement frame (site "measurement"): the centre of
  the butt cap, +z along the handle towards the head, +x the string-bed normal, +y across the head.
  The centre of mass is 0.33 m up the shaft (paper footnote 1).

  Aerodynamics: the string bed is a thin ellipsoid (2 mm) with the projected area of the head, so
  face-on it has strong drag and, at an angle of attack, strong Kutta lift. The strings are porous
  (about 60 % open area), so its blunt-drag and lift coefficients are lowered from MuJoCo's defaults
  (0.5 and 1.0, a solid plate) to 0.35 and 0.6.
-->
<mujoco model="racket">
  <worldbody>
    <body>
      <body name="object">
        <site name="measurement" pos="0 0 0" size="0.006" rgba="1 0 0 1" group="1"/>
        <!-- Grip: 33 mm across (grip size 4 3/8"), 0.19 m long, with butt cap; 0.11 kg. -->
        <geom name="handle" type="cylinder" pos="0 0 0.095" size="0.0165 0.095" mass="0.11" group="0"
              rgba="0.9 0.9 0.9 1" fluidshape="ellipsoid"/>
        <!-- Open throat: two beams from the handle to the bottom of the hoop; 0.02 kg each. -->
        <geom name="throat_l" type="capsule" fromto="0 0.012 0.19 0 0.07 0.395" size="0.009" mass="0.02"
              group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="throat_r" type="capsule" fromto="0 -0.012 0.19 0 -0.07 0.395" size="0.009" mass="0.02"
              group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <!-- Hoop: ellipse with semi-axes 0.151 (z) and 0.116 (y) at z = 0.525, as 16 beams of
             18 mm, 0.13 kg in total. -->
        <geom name="frame00" type="capsule" fromto="0 0.0000 0.6760 0 0.0444 0.6645" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame01" type="capsule" fromto="0 0.0444 0.6645 0 0.0820 0.6318" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame02" type="capsule" fromto="0 0.0820 0.6318 0 0.1072 0.5828" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame03" type="capsule" fromto="0 0.1072 0.5828 0 0.1160 0.5250" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame04" type="capsule" fromto="0 0.1160 0.5250 0 0.1072 0.4672" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame05" type="capsule" fromto="0 0.1072 0.4672 0 0.0820 0.4182" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame06" type="capsule" fromto="0 0.0820 0.4182 0 0.0444 0.3855" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame07" type="capsule" fromto="0 0.0444 0.3855 0 0.0000 0.3740" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame08" type="capsule" fromto="0 0.0000 0.3740 0 -0.0444 0.3855" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame09" type="capsule" fromto="0 -0.0444 0.3855 0 -0.0820 0.4182" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame10" type="capsule" fromto="0 -0.0820 0.4182 0 -0.1072 0.4672" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame11" type="capsule" fromto="0 -0.1072 0.4672 0 -0.1160 0.5250" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame12" type="capsule" fromto="0 -0.1160 0.5250 0 -0.1072 0.5828" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame13" type="capsule" fromto="0 -0.1072 0.5828 0 -0.0820 0.6318" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame14" type="capsule" fromto="0 -0.0820 0.6318 0 -0.0444 0.6645" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <geom name="frame15" type="capsule" fromto="0 -0.0444 0.6645 0 0.0000 0.6760" size="0.009" mass="0.008125" group="0" rgba="0.1 0.1 0.1 1" fluidshape="ellipsoid"/>
        <!-- String bed: 2 mm thick, semi-axes 0.107 x 0.142 m inside the hoop; 0.018 kg. -->
        <geom name="strings" type="ellipsoid" pos="0 0 0.525" size="0.002 0.107 0.142" mass="0.018" group="0"
              rgba="0.8 0.9 0.3 0.6" fluidshape="ellipsoid" fluidcoef="0.35 0.25 1.5 0.6 1.0"/>
      </body>
      <site name="bottom_site" pos="0 0 0" size="0.005" rgba="0 0 0 0"/>
      <site name="top_site" pos="0 0 0.685" size="0.005" rgba="0 0 0 0"/>
      <site name="horizontal_radius_site" pos="0.0165 0.125 0" size="0.005" rgba="0 0 0 0"/>
    </body>
  </worldbody>
</mujoco>
