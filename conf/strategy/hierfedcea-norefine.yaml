# Ablation: crop-family clusters only, no gradient-similarity refinement.
defaults: [hierfedcea]
refine: false
