# @package experiments.heterogeneity
# Paper Fig. 2 (section VIII-B): RMSE_VPD from IID to Full heterogeneity.
title: "Heterogeneity sweep (Fig. 2)"
methods: [fedavg, scaffold, hierfedcea]
grid:
  fleet.heterogeneity: [iid, low, med, high, full]
profiles:
  quick:
    grid:
      fleet.heterogeneity: [iid, med, full]
  # 15 fleets x 5 seeds: its own jobs (the Full level too), so every level is evaluated alike;
  # 30-day final evaluation and no per-round evaluation to fit the 3-hour budget.
  full:
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 0.0
      eval.final-days: 30.0
