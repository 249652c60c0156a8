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
profiles:
  full:   # Table II's full setting (its jobs, shared)
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 6.0
      eval.final-days: 180.0
