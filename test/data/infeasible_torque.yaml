# Deliberately infeasible (test/test_conditions.py): paper-1's reference starts at 1 m/s, and
# holding 1 m/s against the damping alone takes d11 v / r = 10 * 1 / 0.15 = 66.7 N m per wheel,
# above the 40 N m that the controller sends and the plant applies. ofc-check fails it.
/**:
  ros__parameters:
    scenario:
      name: infeasible-torque
      duration: 60.0
/**/plant_simulator:
  ros__parameters:
    initial_pose: [-2.0, 2.0, -0.5]
    torque_limit: 40.0
/**/controller:
  ros__parameters:
    torque_limit: 40.0
/**/reference:
  ros__parameters:
    profile:
      type: tanh_stop
      speed: 0.5
      t_s: 20.0
