# parking at the origin from (1, 1, pi/2) (config/parking.yaml) at its own rate, the simulated plant's
# parameters each drawn uniformly within +-20 % of the nominal ones that the observer and the
# controller use (as paper_1_mismatch.yaml), noise-free pose, the nodes' default loop (no
# sampling_scheme key: the scenario's, midpoint). Success: err_norm < 0.05 at the last sample
# before the end. ofc-study config/studies/parking_mismatch.yaml --out OUT
# The format is in docs/robustness.md.
name: parking-mismatch
scenario: parking
runs: 1000
seed: 2004
chunk_size: 500
times: [1, 5, 10, 30, 60, 90, 119.9]
success:
  error_below: 0.05
  at: 119.9
settling:
  threshold: 0.05
  start: 0.0
  end: 119.9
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
