# Example: park at the origin facing +x from (1, 1, pi/2) (condition C1, a fixed pose).
/**:
  ros__parameters:
    scenario:
      name: parking
      duration: 120.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [1.0, 1.0, 1.5707963267948966]
/**/reference:
  ros__parameters:
    profile:
      type: parking
