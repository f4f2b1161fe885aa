# The default study (issue 11): paper-1 at 100 Hz, the simulated plant's parameters each drawn
# uniformly within +-20 % of the nominal ones that the observer and the controller use, the
# paper's noise-free pose. ofc-study config/studies/paper_1_mismatch.yaml --out OUT
# The format is in docs/robustness.md.
name: paper-1-mismatch
scenario: paper-1
runs: 10000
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
