# Example: a figure-eight at 0.3 m/s, one lap every 40 s, from a start off the path.
/**:
  ros__parameters:
    scenario:
      name: figure-eight
      duration: 80.0
    rate_hz: 200.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [0.5, -0.5, 0.5]
/**/reference:
  ros__parameters:
    profile:
      type: figure_eight
      speed: 0.3
      period: 40.0
