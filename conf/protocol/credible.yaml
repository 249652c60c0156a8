# @package _global_
# The credible protocol (docs/protocol.md): labels from the oracle tuned in closed loop,
# on-policy data (one simulated day per round under the received model, relabelled, over a
# sliding window), feature 6 the integral action Ki I, the training budget chosen by
# benchmarks/budget_sweep.py, and our smoothed refinement rule for HierFedCEA. The values
# are hierfedcea.config.protocol.PRESETS["credible"]; a test keeps the two equal.
protocol: credible
testbed:
  labels: tuned
  data: on-policy
  features: integral-action
num_server_rounds: 60
training:
  lr: 0.2
  local_steps: 5
strategy:
  refinement: smoothed
