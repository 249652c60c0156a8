# Facility-level DP (Algorithm 1 lines 11-12): each tier's round update clipped and noised.
mode: facility
delta: 1.0e-5
clip_global: 1.0
clip_cluster: 1.0
target_epsilon_global: 8.0
target_epsilon_cluster: 4.0
