# An example of every kind of distribution: paper-1 started anywhere within 1 m and 0.5 rad of
# the paper's pose, the estimate started at the paper's pose, pose noise of 1 cm and 0.01 rad,
# a per-wheel torque limit between 20 and 200 N m, +-10 % mismatch on mass and inertia and a
# truncated normal on the damping. The format is in docs/robustness.md.
name: paper-1-noise-limits
scenario: paper-1
runs: 1000
seed: 11
rate_hz: 100.0
chunk_size: 250
times: [1, 5, 10, 20, 29.9, 40, 60]
success:
  error_below: 0.1
  at: 29.9
settling:
  threshold: 0.1
  end: 29.9
success_map: [torque_limit, initial_pose.x]
distributions:
  initial_pose:
    x: {plus_minus: 1.0}
    y: {plus_minus: 1.0}
    phi: {plus_minus: 0.5}
  initial_estimate:
    x_hat: {fixed: -2.0}
    y_hat: {fixed: 2.0}
    phi_hat: {fixed: -0.5}
  plant:
    m_c: {percent: 10}
    I_c: {percent: 10}
    d11: {normal: 0.5, bounds: [8.0, 12.0]}
    d22: {normal: 0.5, bounds: [8.0, 12.0]}
  pose_noise:
    x: {fixed: 0.01}
    y: {fixed: 0.01}
    phi: {fixed: 0.01}
  torque_limit: {uniform: [20.0, 200.0]}
