# circle_mismatch.yaml with the adaptation extension (issue 18): adaptation.method regressor
# (ofc_robot/adaptation.py, docs/derivations.md section 16), its other settings the
# defaults; the same runs, seed and plants as circle_mismatch.yaml, so that the two compare
# run by run. ofc-study config/studies/circle_mismatch_adaptive.yaml --out OUT
# The format is in docs/robustness.md.
name: circle-mismatch-adaptive
scenario:
  file: circle
  adaptation:
    method: regressor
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
