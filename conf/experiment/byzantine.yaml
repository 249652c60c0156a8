# @package experiments.byzantine
# Byzantine robustness (asserted in section IV-D, never shown): 10 / 20 / 30 % of the
# facilities (drawn from the seed) send sign-flipped, scaled (x10) or Gaussian-noise
# (std 1) updates of every shared tier; at 30 %, HierFedCEA's methods are also attacked on
# the global tier only and on the cluster tier only (attack.tiers). Trust weighting with
# and without FLTrust's norm rescaling (aggregation.trust-normalize). Krum is told the true
# number of attackers.
title: "Byzantine robustness"
methods:
  hierfedcea: {strategy: hierfedcea}
  hierfedcea-normalized: {strategy: hierfedcea, aggregation.trust-normalize: true}
  hierfedcea-no-trust: {strategy: hierfedcea, aggregation.trust: false}
  fedavg: {strategy: fedavg}
  krum: {strategy: krum}
  fedmedian: {strategy: fedmedian}
  fedtrimmedavg: {strategy: fedtrimmedavg}
variants:
  clean: {attack.kind: none, attack.fraction: 0.0}
  sign-flip10: {attack.kind: sign-flip, attack.fraction: 0.1, aggregation.krum-byzantine: 3}
  sign-flip20: {attack.kind: sign-flip, attack.fraction: 0.2, aggregation.krum-byzantine: 6}
  sign-flip30: {attack.kind: sign-flip, attack.fraction: 0.3, aggregation.krum-byzantine: 9}
  scale10: {attack.kind: scale, attack.fraction: 0.1, aggregation.krum-byzantine: 3}
  scale20: {attack.kind: scale, attack.fraction: 0.2, aggregation.krum-byzantine: 6}
  scale30: {attack.kind: scale, attack.fraction: 0.3, aggregation.krum-byzantine: 9}
  gaussian10: {attack.kind: gaussian, attack.fraction: 0.1, aggregation.krum-byzantine: 3}
  gaussian20: {attack.kind: gaussian, attack.fraction: 0.2, aggregation.krum-byzantine: 6}
  gaussian30: {attack.kind: gaussian, attack.fraction: 0.3, aggregation.krum-byzantine: 9}
  sign-flip30-global: {attack.kind: sign-flip, attack.fraction: 0.3, attack.tiers: global}
  sign-flip30-cluster: {attack.kind: sign-flip, attack.fraction: 0.3, attack.tiers: cluster}
  scale30-global: {attack.kind: scale, attack.fraction: 0.3, attack.tiers: global}
  scale30-cluster: {attack.kind: scale, attack.fraction: 0.3, attack.tiers: cluster}
  gaussian30-global: {attack.kind: gaussian, attack.fraction: 0.3, attack.tiers: global}
  gaussian30-cluster: {attack.kind: gaussian, attack.fraction: 0.3, attack.tiers: cluster}
# one tier only means something for the methods that have both shared tiers
variant_methods:
  sign-flip30-global: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
  sign-flip30-cluster: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
  scale30-global: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
  scale30-cluster: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
  gaussian30-global: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
  gaussian30-cluster: [hierfedcea, hierfedcea-normalized, hierfedcea-no-trust]
analysis:
  clean-variant: clean
profiles:
  full:   # 2 seeds, 30 rounds, 30-day final evaluation, no per-round evaluation (3-hour budget)
    seeds: [0, 1]
    overrides:
      num-facilities: 30
      num-server-rounds: 30
      eval.round-hours: 0.0
      eval.final-days: 30.0
  quick:   # 8 facilities: 2 attackers at 30 %; Krum needs n > 2 f + 2
    select_variants: [clean, sign-flip30, scale30, gaussian30, sign-flip30-cluster]
    variants:
      sign-flip30: {aggregation.krum-byzantine: 2}
      scale30: {aggregation.krum-byzantine: 2}
      gaussian30: {aggregation.krum-byzantine: 2}
