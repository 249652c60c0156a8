# @package experiments.table2
# Paper Table II (section VIII-A): 9 methods x 5 seeds, 30 facilities, 180-day evaluation.
# Federated methods use the default privacy setting (DP-SGD calibrated to the paper's tier
# targets 8 / 4); Local-Only releases nothing; Centralized and Current-TL pool raw data.
# Every method also runs its clip-only control (the same per-example clipping and sampling,
# no noise), so the utility cost of privacy is measured against clipping, not against nothing.
title: "Table II: federation benefit (9 methods)"
methods: [local, centralized, current-tl, fedavg, fedprox, scaffold, perfedavg, fedper, hierfedcea]
variants:
  main: {}                            # the paper's setting (no overrides: shared jobs)
  clip-only: ${controls.clip_only}
analysis:
  main-variant: main
  clip-variant: clip-only
  threshold-kpa: 0.10          # rounds to fleet-mean RMSE_VPD < 0.10 kPa (the paper's)
  relative-threshold: 0.9      # rounds to fleet-mean RMSE_VPD < 0.9 x the round-0 model's
  energy-reference: local      # energy reduction vs Local-Only
  wilcoxon-against: current-tl
profiles:
  full:
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 6.0
      eval.final-days: 180.0
