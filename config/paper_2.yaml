# Section V, second simulation: v_d = 0, w_d = 0.2, the reference turns on the spot (C2).
# A ROS 2 parameter file: `/**` is shared by every node, each `/**/NAME` section belongs to the
# node NAME in any namespace. ofc-sim reads the same file.
/**:
  ros__parameters:
    scenario:
      name: paper-2
      duration: 100.0
    rate_hz: 100.0
    robot:
      r: 0.15
      b: 0.75
      a: 0.3
      m_c: 30.0
      m_w: 1.0
      I_c: 15.625
      I_w: 0.005
      I_m: 0.0025
      d11: 10.0
      d22: 10.0
    # The observer's gains: the observer runs (12) with them, the controller predicts with them.
    observer_gains:
      k01: [1.0, 1.0, 1.0]
      p01: [1.0, 1.0, 1.0]
      p02: [1.0, 1.0]
/**/plant_simulator:
  ros__parameters:
    initial_pose: [-2.0, 2.0, -0.5]
    initial_wheel_speeds: [0.0, 0.0]
    max_substep: 0.001
/**/observer:
  ros__parameters:
    method: rk4-foh
    initial_estimate: [0.0, 0.0, 0.0, 0.0, 0.0]
/**/controller:
  ros__parameters:
    gains:
      c1: 2.0
      c2: 2.0
      c3: 2.0
      c4: 2.0
      delta_v: 0.1
      delta_w: 0.1
      lambda1: 0.5
      lambda2: 0.1
      lambda3: 0.5
/**/reference:
  ros__parameters:
    initial_pose: [0.0, 0.0, 0.0]
    profile:
      type: spin
      yaw_rate: 0.2
