# @package experiments.ablations
# Ablations of HierFedCEA: no trust weighting, no cluster refinement, flat tiers
# (everything global), no proximal term; and the refinement variant (ours, not the
# paper's) beside the paper's rule, with its moves and flip-backs per run.
title: "Ablations"
methods:
  hierfedcea: {strategy: hierfedcea}
  no-trust: {strategy: hierfedcea, aggregation.trust: false}
  no-refine: {strategy: hierfedcea, aggregation.refine: false}
  flat-tiers: {strategy: hierfedcea, aggregation.tier-map: flat}
  no-prox: {strategy: hierfedcea, training.prox-mu: 0.0}
  refine-variant: ${controls.refine_variant}
analysis:
  full: hierfedcea
  threshold-kpa: 0.10
  relative-threshold: 0.9
profiles:
  full:   # Table II's setting (its HierFedCEA jobs are shared) on 3 seeds
    seeds: [0, 1, 2]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 6.0
      eval.final-days: 180.0
