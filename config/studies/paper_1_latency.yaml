# The default study (paper_1_mismatch.yaml: paper-1 at 100 Hz, +-20 % plant mismatch) with a
# pose latency drawn per run, uniform in [0, 30] ms, and a jitter of up to 5 ms per pose, as
# the plant simulator node's pose_latency, pose_latency_jitter and latency_seed; the
# controller predicts over the latency (latency_compensation, the default).
# ofc-study config/studies/paper_1_latency.yaml --out OUT. The format is in docs/robustness.md.
name: paper-1-latency
scenario: paper-1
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
success_map: [pose_latency, plant.d11]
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
  pose_latency: {uniform: [0.0, 0.03]}
  pose_latency_jitter: {fixed: 0.005}
