# DP-SGD (record level) calibrated to the paper's tier targets: epsilon 8 (physics), 4 (crop)
# at delta 1e-5 over the planned rounds. The joint epsilon of both releases is what holds.
mode: sample
delta: 1.0e-5
clip_global: 1.0
clip_cluster: 1.0
clip_local: 1.0
target_epsilon_global: 8.0
target_epsilon_cluster: 4.0
target_epsilon_local: 1.0
local_tier: noised
