# A reference made for identification (ofc-identify, docs/derivations.md section 15): the
# robot drives forward at a speed and turns at a yaw rate that each carry three frequencies with
# no common period, so that the sum and the difference of the wheel speeds (and so each wheel)
# accelerate, turn and coast in ever new combinations: m11, m12 from the accelerations, c from
# turning while moving, d11 and d22 from each wheel's speed. v_d stays in [0.26, 0.54] m/s
# and every condition passes (.venv/bin/ofc-check --scenario identify: k* = 0.37 < 1; the
# reference alone needs at most 79 N m, well inside the 200 N m torque_limit). The plant
# starts on the reference.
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
      w_d: '0.5*sin(0.6*t) + 0.3*sin(1.7*t + 0.5) + 0.15*sin(3.7*t + 1.0)'
