# paper-1 under +-20 % plant mismatch (as paper_1_mismatch.yaml: its first 1000 runs, seed
# and plants) and a 5-degree slope that rises towards the odom frame's +x, in the plant
# only (issue 18), with the adaptation extension (adaptation.method regressor, its other
# settings the defaults). ofc-study config/studies/paper_1_slope_adaptive.yaml --out OUT
# The format is in docs/robustness.md.
name: paper-1-slope-adaptive
scenario:
  file: paper-1
  adaptation:
    method: regressor
  disturbance:
    slope_angle: 0.08726646259971647  # 5 degrees, rising towards +x (slope_direction 0)
runs: 1000
seed: 2004
rate_hz: 100.0
chunk_size: 500
times: [1, 2, 5, 10, 20, 29.9, 30.1, 40, 60]
success:
  error_below: 0.05
  at: 29.9
settling:
  threshold: 0.05
  start: 0.0
  end: 29.9
success_map: [plant.d11, plant.d22]
worst: 10
distributions:
  plant:
    m_c: {percent: 20}
    I_c: {percent: 20}
    d11: {percent: 20}
    d22: {percent: 20}
    a: {percent: 20}
    r: {percent: 20}
    b: {percent: 20}
