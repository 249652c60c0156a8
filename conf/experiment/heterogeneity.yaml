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
