# A path planned into a reference (issue #17, ofc_robot/planning.py): a grid planner's jagged
# polyline (5 cm cells: a straight run, a staircase diagonal and two 90-degree corners), given
# at t = 1 s, followed near its points and ending at rest on its last pose. A ROS 2 parameter
# file, like config/paper_1.yaml; ofc-sim reads the same file.
/**:
  ros__parameters:
    scenario:
      name: path
      duration: 45.0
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
    initial_pose: [0.0, 0.0, 0.0]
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
    planning:
      max_speed: 0.5
      max_acceleration: 0.5
      max_jerk: 1.0
      max_yaw_rate: 1.0
      max_lateral_acceleration: 0.3
      max_yaw_acceleration: 1.0
      max_yaw_jerk: 2.0
      allow_reverse: true
      allow_spin: true
      max_goal_distance: 50.0
      path_tolerance: 0.04
      torque_limit: 160.0
    recovery:
      enabled: true
      position_threshold: 0.05
      yaw_threshold: 0.0873
      settle_time: 1.0
    profile:
      type: goals
      path:
        time: 1.0
        yaw: 3.1416
        x: [0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3, 0.35, 0.4, 0.45, 0.5, 0.55, 0.6, 0.65, 0.7, 0.75, 0.8,
           0.85, 0.9, 0.95, 1, 1.05, 1.1, 1.15, 1.2, 1.25, 1.3, 1.35, 1.4, 1.45, 1.5,
           1.55, 1.55, 1.6, 1.6, 1.65, 1.65, 1.7, 1.7, 1.75, 1.75, 1.8, 1.8, 1.85, 1.85,
           1.9, 1.9, 1.95, 1.95, 2, 2, 2.05, 2.05, 2.1, 2.1, 2.15, 2.15, 2.2, 2.2, 2.25,
           2.25, 2.3, 2.3, 2.35, 2.35, 2.4, 2.4, 2.45, 2.45, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5,
           2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5,
           2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.45, 2.4, 2.35, 2.3, 2.25,
           2.2, 2.15, 2.1, 2.05, 2, 1.95, 1.9, 1.85, 1.8, 1.75, 1.7, 1.65, 1.6, 1.55, 1.5,
           1.45, 1.4, 1.35, 1.3, 1.25, 1.2, 1.15, 1.1, 1.05, 1]
        y: [0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0,
           0, 0, 0.05, 0.05, 0.1, 0.1, 0.15, 0.15, 0.2, 0.2, 0.25, 0.25, 0.3, 0.3, 0.35,
           0.35, 0.4, 0.4, 0.45, 0.45, 0.5, 0.5, 0.55, 0.55, 0.6, 0.6, 0.65, 0.65, 0.7,
           0.7, 0.75, 0.75, 0.8, 0.8, 0.85, 0.85, 0.9, 0.9, 0.95, 0.95, 1, 1.05, 1.1,
           1.15, 1.2, 1.25, 1.3, 1.35, 1.4, 1.45, 1.5, 1.55, 1.6, 1.65, 1.7, 1.75, 1.8,
           1.85, 1.9, 1.95, 2, 2.05, 2.1, 2.15, 2.2, 2.25, 2.3, 2.35, 2.4, 2.45, 2.5, 2.5,
           2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5,
           2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5, 2.5]
