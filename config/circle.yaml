# Example: a circle of radius 2 m at 0.4 m/s (condition C3), with the paper's robot and gains.
/**:
  ros__parameters:
    scenario:
      name: circle
      duration: 60.0
    rate_hz: 200.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [1.0, -1.0, 1.0]
/**/reference:
  ros__parameters:
    initial_pose: [0.0, 0.0, 0.0]
    profile:
      type: circle
      speed: 0.4
      radius: 2.0
