# @package experiments.ablations
# Ablations of HierFedCEA: no trust weighting, no cluster refinement, flat tiers
# (everything global), no proximal term.
title: "Ablations"
methods:
  hierfedcea: {strategy: hierfedcea}
  no-trust: {strategy: hierfedcea, aggregation.trust: false}
  no-refine: {strategy: hierfedcea, aggregation.refine: false}
  flat-tiers: {strategy: hierfedcea, aggregation.tier-map: flat}
  no-prox: {strategy: hierfedcea, training.prox-mu: 0.0}
profiles:
  full:   # Table II's setting (its HierFedCEA jobs are shared) on 3 seeds
    seeds: [0, 1, 2]
