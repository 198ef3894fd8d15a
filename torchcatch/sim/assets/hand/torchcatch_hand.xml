<!--
  torchcatch hand: a palm, three fingers of three phalanges and an opposing thumb of two phalanges,
  driven by ONE position actuator on ONE fixed tendon (an "adaptive synergy", as in the Pisa/IIT SoftHand):
  the tendon pulls every flexion joint through its own moment arm, so the fingers wrap around an object
  and a blocked phalanx does not stop the others.

  Frames. The root body `palm` is mounted on the arm's flange (robosuite's `right_hand` body); its frame,
  and the coinciding site `palm`, is the PALM FRAME used by the catching models:
    origin  centre of the palm's inner (grasping) surface,
    +x      palm normal, pointing OUT of the palm towards a grasped object (eq. 12 uses this axis),
    +z      along the fingers, from the wrist to the finger tips (parallel to the flange axis),
    +y      = z cross x, across the palm.
  Open hand (synergy 0): all fingers straight along +z in the palm plane, the thumb pointing 45 degrees
  out of the palm towards the wrist. Closed (synergy 1): every joint at its upper limit.

  Synergy. Tendon length L = sum_i c_i q_i with moment arms c_i; L = 0 open, L = L_closed = 0.14434 m
  with every joint at its upper limit (3 * (0.010 * 1.57 + 0.008 * 1.75 + 0.006 * 1.40) +
  0.012 * 1.57 + 0.008 * 1.40). The finger state is s = L / L_closed in [0, 1].
  Each joint has stiffness k_i = alpha c_i / qmax_i, damping d_i = beta c_i / qmax_i and an inertia
  (armature + the phalanges it carries) of about gamma c_i / qmax_i (alpha = 30 N, beta = 5 N s,
  gamma = 0.08 kg; the base joints' armature is lowered by the ~2.4e-4 kg m^2 the finger adds). The
  joint limits are as stiff as the contacts (solreflimit 0.004 s). With these, the free hand
  moves every joint proportionally, u_i = q_i / qmax_i = s, and obeys the 1-D law
  gamma u'' + beta u' + alpha u = F, F = tendon force (saturating at 100 N): it closes fully in about
  80 ms (tests/sim/test_hand.py measures it).

  Contacts. Hand geoms have priority 1 so that their contact parameters (condim, friction, solref,
  solimp) win over those of any object. solref time constant 0.004 s = 2 x the 2 ms physics step (the
  stiffest that MuJoCo integrates stably): a 7 m/s object is stopped within ~2 steps (~2 cm), less than
  the half-thickness of palm (3 cm) or phalanx (2 cm) plus its own radius, so it does not tunnel.
  Hand geoms do not collide with each other (contype 1, conaffinity 2), only with objects, floor, arm.

  Units: SI, angles in radians (robosuite's compiler uses radians).
-->
<mujoco model="torchcatch_hand">
  <default>
    <!-- robosuite inlines flat default classes only: every element names its class explicitly. -->
    <default class="visual">
      <geom contype="0" conaffinity="0" group="1" density="0" rgba="0.25 0.25 0.28 1"/>
    </default>
    <default class="collision">
      <!-- friction: sliding 1.0 (rubber pad on plastic/cardboard), torsional 0.01 m, rolling 1e-4 m.
           condim 4 adds torsional friction so a handle held off its centre of mass does not spin.
           solimp 0.95-0.99 over 1 mm: hard contacts. -->
      <geom group="0" contype="1" conaffinity="2" priority="1" condim="4" friction="1.0 0.01 0.0001"
        solref="0.004 1" solimp="0.95 0.99 0.001" rgba="0.5 0.5 0.5 1"/>
    </default>
    <!-- Flexion joints; stiffness, damping = (30 N, 5 N s) * c / qmax; armature = 0.08 kg * c / qmax minus
         the inertia of the phalanges the joint carries (MCP 2.4e-4, PIP 4.8e-5, DIP 5e-6 kg m^2), see above. -->
    <default class="finger_mcp">
      <!-- c = 0.010 m, qmax = 1.57 rad (90 deg) -->
      <joint type="hinge" axis="0 1 0" limited="true" range="0 1.57" stiffness="0.1911" damping="0.0318"
        armature="0.000270" solreflimit="0.004 1"/>
    </default>
    <default class="finger_pip">
      <!-- c = 0.008 m, qmax = 1.75 rad (100 deg) -->
      <joint type="hinge" axis="0 1 0" limited="true" range="0 1.75" stiffness="0.1371" damping="0.0229"
        armature="0.000318" solreflimit="0.004 1"/>
    </default>
    <default class="finger_dip">
      <!-- c = 0.006 m, qmax = 1.40 rad (80 deg) -->
      <joint type="hinge" axis="0 1 0" limited="true" range="0 1.40" stiffness="0.1286" damping="0.0214"
        armature="0.000338" solreflimit="0.004 1"/>
    </default>
    <default class="thumb_mcp">
      <!-- c = 0.012 m, qmax = 1.57 rad; axis -y so that positive flexion turns the thumb towards +x -->
      <joint type="hinge" axis="0 -1 0" limited="true" range="0 1.57" stiffness="0.2293" damping="0.0382"
        armature="0.000611" solreflimit="0.004 1"/>
    </default>
    <default class="thumb_ip">
      <!-- c = 0.008 m, qmax = 1.40 rad -->
      <joint type="hinge" axis="0 -1 0" limited="true" range="0 1.40" stiffness="0.1714" damping="0.0286"
        armature="0.000457" solreflimit="0.004 1"/>
    </default>
  </default>

  <worldbody>
    <!-- Palm frame 8 cm out along the flange axis (3 cm wrist adapter + half the 10 cm palm length) and
         1.5 cm off it (half the palm thickness, so the flange axis runs through the middle of the palm
         plate), axes parallel to the flange's: the palm normal is the flange frame's +x. With the home
         posture (torchcatch.robot.limits.IIWA_HOME) the palm then faces the thrower (-x) with the
         fingers up. -->
    <body name="palm" pos="0.015 0 0.08">
      <!-- 0.15 kg wrist adapter + 0.35 kg palm (motor and tendon pulley inside), centre of mass in the plate -->
      <inertial pos="-0.015 0 -0.02" mass="0.5" diaginertia="0.0011 0.0009 0.0004"/>
      <site name="palm" pos="0 0 0" size="0.005" rgba="1 0 0 1" group="2"/>
      <site name="ft_frame" pos="-0.015 0 -0.08" size="0.005" rgba="1 0 0 0" group="2"/>
      <!-- wrist adapter: 3.5 cm radius disk of 3 cm between the flange (z = -0.08) and the palm (z = -0.05) -->
      <geom name="wrist_visual" class="visual" type="cylinder" pos="-0.015 0 -0.065" size="0.035 0.015"/>
      <geom name="wrist_collision" class="collision" type="cylinder" pos="-0.015 0 -0.065" size="0.035 0.015"/>
      <!-- palm plate: 3 cm thick (x), 9 cm wide (y), 10 cm long (z); inner surface at x = 0 -->
      <geom name="palm_visual" class="visual" type="box" pos="-0.015 0 0" size="0.015 0.045 0.05"/>
      <geom name="palm_collision" class="collision" type="box" pos="-0.015 0 0" size="0.015 0.045 0.05"/>
      <!-- robosuite's end-effector body and sites, at the palm frame -->
      <body name="eef" pos="0 0 0">
        <site name="grip_site" pos="0 0 0" size="0.01" rgba="1 0 0 0" type="sphere" group="1"/>
        <site name="ee" pos="0 0 0" size="0.01" rgba="0 0 1 0" type="sphere" group="1"/>
        <!-- axis markers 0.1 m long, 5 mm thick -->
        <site name="ee_x" pos="0.1 0 0" size="0.005 .1" quat="0.707105 0 0.707108 0" rgba="1 0 0 0"
          type="cylinder" group="1"/>
        <site name="ee_y" pos="0 0.1 0" size="0.005 .1" quat="0.707105 0.707108 0 0" rgba="0 1 0 0"
          type="cylinder" group="1"/>
        <site name="ee_z" pos="0 0 0.1" size="0.005 .1" quat="1 0 0 0" rgba="0 0 1 0" type="cylinder"
          group="1"/>
        <site name="grip_site_cylinder" pos="0 0 0" size="0.005 10" rgba="0 1 0 0" type="cylinder"
          group="1"/>
      </body>

      <!-- Fingers at y = -3, 0, +3 cm on the palm's top edge (z = 5 cm). Phalanges 4.5, 3.5, 3 cm long,
           capsules of radius 1 cm (2 cm thick, human-finger size and thick enough not to be tunnelled);
           masses 30, 20, 15 g (tendon-driven: the motor sits in the palm). -->
      <body name="f1_proximal" pos="0 -0.03 0.05">
        <inertial pos="0 0 0.0225" mass="0.03" diaginertia="6.0e-6 6.0e-6 1.5e-6"/>
        <joint name="f1_mcp" class="finger_mcp"/>
        <geom name="f1_proximal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.045" size="0.01"/>
        <geom name="f1_proximal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.045"
          size="0.01"/>
        <body name="f1_middle" pos="0 0 0.045">
          <inertial pos="0 0 0.0175" mass="0.02" diaginertia="2.6e-6 2.6e-6 1.0e-6"/>
          <joint name="f1_pip" class="finger_pip"/>
          <geom name="f1_middle_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.035" size="0.01"/>
          <geom name="f1_middle_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.035"
            size="0.01"/>
          <body name="f1_distal" pos="0 0 0.035">
            <inertial pos="0 0 0.015" mass="0.015" diaginertia="1.5e-6 1.5e-6 0.75e-6"/>
            <joint name="f1_dip" class="finger_dip"/>
            <geom name="f1_distal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.03" size="0.01"/>
            <geom name="f1_distal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.03"
              size="0.01"/>
          </body>
        </body>
      </body>
      <body name="f2_proximal" pos="0 0 0.05">
        <inertial pos="0 0 0.0225" mass="0.03" diaginertia="6.0e-6 6.0e-6 1.5e-6"/>
        <joint name="f2_mcp" class="finger_mcp"/>
        <geom name="f2_proximal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.045" size="0.01"/>
        <geom name="f2_proximal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.045"
          size="0.01"/>
        <body name="f2_middle" pos="0 0 0.045">
          <inertial pos="0 0 0.0175" mass="0.02" diaginertia="2.6e-6 2.6e-6 1.0e-6"/>
          <joint name="f2_pip" class="finger_pip"/>
          <geom name="f2_middle_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.035" size="0.01"/>
          <geom name="f2_middle_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.035"
            size="0.01"/>
          <body name="f2_distal" pos="0 0 0.035">
            <inertial pos="0 0 0.015" mass="0.015" diaginertia="1.5e-6 1.5e-6 0.75e-6"/>
            <joint name="f2_dip" class="finger_dip"/>
            <geom name="f2_distal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.03" size="0.01"/>
            <geom name="f2_distal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.03"
              size="0.01"/>
          </body>
        </body>
      </body>
      <body name="f3_proximal" pos="0 0.03 0.05">
        <inertial pos="0 0 0.0225" mass="0.03" diaginertia="6.0e-6 6.0e-6 1.5e-6"/>
        <joint name="f3_mcp" class="finger_mcp"/>
        <geom name="f3_proximal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.045" size="0.01"/>
        <geom name="f3_proximal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.045"
          size="0.01"/>
        <body name="f3_middle" pos="0 0 0.045">
          <inertial pos="0 0 0.0175" mass="0.02" diaginertia="2.6e-6 2.6e-6 1.0e-6"/>
          <joint name="f3_pip" class="finger_pip"/>
          <geom name="f3_middle_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.035" size="0.01"/>
          <geom name="f3_middle_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.035"
            size="0.01"/>
          <body name="f3_distal" pos="0 0 0.035">
            <inertial pos="0 0 0.015" mass="0.015" diaginertia="1.5e-6 1.5e-6 0.75e-6"/>
            <joint name="f3_dip" class="finger_dip"/>
            <geom name="f3_distal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.03" size="0.01"/>
            <geom name="f3_distal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.03"
              size="0.01"/>
          </body>
        </body>
      </body>

      <!-- Thumb on the palm's centre line, 1 cm above its bottom edge (z = -4 cm). Its frame is turned
           135 deg about y (quat = (cos 67.5, 0, sin 67.5, 0)) so that the thumb points 45 deg out of the
           palm towards the wrist when open. Phalanges 4.5 and 4 cm, radius 1.1 cm, 35 and 20 g. -->
      <body name="thumb_proximal" pos="0 0 -0.04" quat="0.382683 0 0.923880 0">
        <inertial pos="0 0 0.0225" mass="0.035" diaginertia="7.0e-6 7.0e-6 2.1e-6"/>
        <joint name="thumb_mcp" class="thumb_mcp"/>
        <geom name="thumb_proximal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.045"
          size="0.011"/>
        <geom name="thumb_proximal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.045"
          size="0.011"/>
        <body name="thumb_distal" pos="0 0 0.045">
          <inertial pos="0 0 0.02" mass="0.02" diaginertia="3.3e-6 3.3e-6 1.2e-6"/>
          <joint name="thumb_ip" class="thumb_ip"/>
          <geom name="thumb_distal_visual" class="visual" type="capsule" fromto="0 0 0 0 0 0.04"
            size="0.011"/>
          <geom name="thumb_distal_collision" class="collision" type="capsule" fromto="0 0 0 0 0 0.04"
            size="0.011"/>
        </body>
      </body>
    </body>
  </worldbody>

  <tendon>
    <!-- coef = moment arm (m) of the tendon at each joint; see the header for L_closed. -->
    <fixed name="synergy">
      <joint joint="f1_mcp" coef="0.010"/>
      <joint joint="f1_pip" coef="0.008"/>
      <joint joint="f1_dip" coef="0.006"/>
      <joint joint="f2_mcp" coef="0.010"/>
      <joint joint="f2_pip" coef="0.008"/>
      <joint joint="f2_dip" coef="0.006"/>
      <joint joint="f3_mcp" coef="0.010"/>
      <joint joint="f3_pip" coef="0.008"/>
      <joint joint="f3_dip" coef="0.006"/>
      <joint joint="thumb_mcp" coef="0.012"/>
      <joint joint="thumb_ip" coef="0.008"/>
    </fixed>
  </tendon>

  <actuator>
    <!-- ctrl = target tendon length in [0, L_closed]. kp = 3e4 N/m saturates the 100 N force range
         2.3% of the stroke before the target, so the grip force is the full 100 N (1 N m at a finger's
         base joint, ~10 N at its tip) whatever the object's size; kv = 139 N s/m critically damps the
         final approach (kv L_closed = 20 N s in the 1-D law). -->
    <position name="synergy" tendon="synergy" ctrllimited="true" ctrlrange="0 0.14434" kp="30000" kv="139"
      forcelimited="true" forcerange="-100 100"/>
  </actuator>

  <sensor>
    <force name="force_ee" site="ft_frame"/>
    <torque name="torque_ee" site="ft_frame"/>
  </sensor>
</mujoco>
