# Ablation: tier 1 weighted by n_k only (no FLTrust trust scores).
defaults: [hierfedcea]
trust: false
