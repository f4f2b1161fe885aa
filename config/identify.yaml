# A reference made for identification (ofc-identify, docs/derivations.md section 15): the
# robot drives forward at a speed and turns at a yaw rate that each carry three frequencies with
# no common period, so that the sum and the difference of the wheel speeds (and so each wheel)
# accelerate, turn and coast in ever new combinations: m11, m12 from the accelerations, c from
# turning while moving, d11 and d22 from each wheel's speed. The turns go both ways, left more
# than right (the 0.3 rad/s offset), so that the path loops and stays in about 3 m x 3.5 m over
# 60 s. v_d stays in [0.26, 0.54] m/s and |w_d| below 1.8 rad/s; every condition passes
# (.venv/bin/ofc-check --scenario identify: k* = 0.37 < 1; the reference alone needs at most
# 115 N m, inside the 200 N m torque_limit). The plant starts on the reference.
/**:
  ros__parameters:
    scenario:
      name: identify
      duration: 60.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [0.0, 0.0, 0.0]
/**/reference:
  ros__parameters:
    initial_pose: [0.0, 0.0, 0.0]
    profile:
      type: expression
      v_d: '0.4 + 0.1*sin(0.9*t) + 0.06*sin(2.3*t) + 0.04*sin(4.1*t)'
      w_d: '0.3 + 0.8*sin(0.6*t) + 0.45*sin(1.7*t + 0.5) + 0.25*sin(3.7*t + 1.0)'
