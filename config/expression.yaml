# Example of a user-defined profile: formulas in t, differentiated symbolically.
# Accelerate smoothly to 0.4 m/s while turning left, then straighten out.
/**:
  ros__parameters:
    scenario:
      name: expression
      duration: 40.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [-1.0, 0.5, 0.0]
/**/reference:
  ros__parameters:
    profile:
      type: expression
      v_d: '0.2*(1 + tanh(t - 5))'
      w_d: '0.3*exp(-((t - 10)/4)**2)'
