# Waiting for goals (issue #17, ofc_robot/planning.py): no scheduled goal. The reference starts
# at the first valid pose and holds that pose (initial_pose_mode first_pose), wherever the
# robot stands in odom, until a goal comes on goal_pose or a path on path (README, "Sending the
# robot somewhere"). A ROS 2 parameter file for the nodes on a robot, in real time.
/**:
  ros__parameters:
    scenario:
      name: goals_wait
      duration: 40.0  # ofc-check and ofc-sim only: real time runs on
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
    start_mode: first_pose
    initial_pose_mode: first_pose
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
    # Off: a robot pushed while it waits is not driven back (set true to hold the pose).
    recovery:
      enabled: false
      position_threshold: 0.05
      yaw_threshold: 0.0873
      settle_time: 1.0
    profile:
      type: goals
