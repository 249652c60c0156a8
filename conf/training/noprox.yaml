# Ablation: no proximal term.
defaults: [paper]
prox_mu: 0.0
