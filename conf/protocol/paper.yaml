# @package _global_
# The paper's protocol (docs/protocol.md): SIMC labels at the state logged under the
# commissioning PI, a fixed 10-day window, the paper's 7 features, lr 0.01 and E = 5
# (training: paper), Algorithm 1's refinement rule. The values are
# hierfedcea.config.protocol.PRESETS["paper"]; a test keeps the two equal.
protocol: paper
testbed:
  labels: simc
  data: logged
  features: paper
num_server_rounds: 100
training:
  lr: 0.01
  local_steps: 5
strategy:
  refinement: paper
