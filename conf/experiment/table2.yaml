# @package experiments.table2
# Paper Table II (section VIII-A): 9 methods x 5 seeds, 30 facilities, 180-day evaluation.
# Federated methods use the default privacy setting (DP-SGD calibrated to the paper's tier
# targets 8 / 4); Local-Only releases nothing; Centralized and Current-TL pool raw data.
title: "Table II: federation benefit (9 methods)"
methods: [local, centralized, current-tl, fedavg, fedprox, scaffold, perfedavg, fedper, hierfedcea]
analysis:
  threshold-kpa: 0.10          # rounds to fleet-mean RMSE_VPD < 0.10 kPa
  energy-reference: local      # energy reduction vs Local-Only
  wilcoxon-against: current-tl
