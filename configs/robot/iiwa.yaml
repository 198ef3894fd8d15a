# robosuite's IIWA with the custom torchcatch hand, as the simulator builds it (torchcatch.sim.robot).
# Loaded into torchcatch.robot.chain.RobotConfig. Angles in rad, speeds in rad/s.
robot: iiwa
hand: torchcatch_hand          # torchcatch_hand | bare (robosuite's robot.xml with a palm site 10 cm past the flange)
# Ready-to-catch posture (torchcatch.robot.limits.IIWA_HOME): palm at (-0.55, 0, 0.79) m facing the thrower.
home: [0.0, -0.2, 0.0, 1.7, 0.0, 1.5, 0.0]
limits:
  # Conservative ranges (paper Sec. II-B2): 5 deg inside the model's +-170, 120, 170, 120, 170, 120, 175 deg.
  lower: [-2.87979, -2.00713, -2.87979, -2.00713, -2.87979, -2.00713, -2.96706]
  upper: [2.87979, 2.00713, 2.87979, 2.00713, 2.87979, 2.00713, 2.96706]
  # lwr4: KUKA LWR 4+ (the paper's robot), 112.5 deg/s on joints 1-4, 180 deg/s on joints 5-7;
  # lbr_iiwa14: KUKA LBR iiwa 14, 85, 85, 100, 75, 130, 135, 135 deg/s.
  velocity_preset: lwr4
  velocity: null               # 7 values in rad/s override the preset
  acceleration: null           # 7 values in rad/s^2; null = unlimited
seed: 0
