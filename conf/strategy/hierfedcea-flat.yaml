# Ablation: flat tiers, every parameter in the global tier.
defaults: [hierfedcea]
tier_map: flat
