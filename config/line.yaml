# Example: a straight line at 0.5 m/s along the x axis, starting 1 m to the left of it.
/**:
  ros__parameters:
    scenario:
      name: line
      duration: 40.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [0.0, 1.0, 0.0]
/**/reference:
  ros__parameters:
    profile:
      type: line
      speed: 0.5
