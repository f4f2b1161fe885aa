# the circle of radius 2 m at 0.4 m/s (config/circle.yaml) at its own rate, the simulated plant's
# parameters each drawn uniformly within +-20 % of the nominal ones that the observer and the
# controller use (as paper_1_mismatch.yaml), noise-free pose, the nodes' default loop (no
# sampling_scheme key: the scenario's, midpoint). Success: err_norm < 0.05 at the last sample
# before the end. ofc-study config/studies/circle_mismatch.yaml --out OUT
# The format is in docs/robustness.md.
name: circle-mismatch
scenario: circle
runs: 1000
seed: 2004
chunk_size: 500
times: [1, 2, 5, 10, 20, 30, 40, 50, 59.9]
success:
  error_below: 0.05
  at: 59.9
settling:
  threshold: 0.05
  start: 0.0
  end: 59.9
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
