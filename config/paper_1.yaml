# Section V, first simulation: track v_d = 0.5 (tanh(t_s - t) + 1), then park; an impact sets
# y = 1.5 at t_m = 30 s. A ROS 2 parameter file: `/**` is shared by every node, each
# `/**/NAME` section belongs to the node NAME in any namespace. ofc-sim reads the same file.
/**:
  ros__parameters:
    scenario:
      name: paper-1
      duration: 60.0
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
    events:
      time: [30.0]
      field: ['y']
      value: [1.5]
      mode: ['set']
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
      type: tanh_stop
      speed: 0.5
      t_s: 20.0
