# @package experiments.communication
# Communication (section VI): payload and the bytes Flower actually serialises, per
# facility per round, and the total for K = 30, T = 100 against the paper's 840 KB.
# Same jobs as Table II (shared, run once).
title: "Communication cost"
methods: [fedavg, fedprox, scaffold, perfedavg, fedper, hierfedcea]
analysis:
  paper-total-bytes: 840000
  paper-facilities: 30
  paper-rounds: 100
