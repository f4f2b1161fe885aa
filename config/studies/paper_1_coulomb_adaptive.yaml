# paper-1 under +-20 % plant mismatch (as paper_1_mismatch.yaml: its first 1000 runs, seed
# and plants) and 2 N m of Coulomb friction on each wheel, in the plant only (issue 18),
# with the adaptation extension (adaptation.method regressor, its other settings the
# defaults). ofc-study config/studies/paper_1_coulomb_adaptive.yaml --out OUT
# The format is in docs/robustness.md.
name: paper-1-coulomb-adaptive
scenario:
  file: paper-1
  adaptation:
    method: regressor
  disturbance:
    coulomb_torque: [2.0, 2.0]  # [N m] per wheel, smooth sign of width coulomb_speed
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
