# The paper's literal noise multipliers z_G = 0.8, z_C = 1.0 (section VII-B), record level.
mode: sample
noise_global: 0.8
noise_cluster: 1.0
noise_local: 1.0
