# @package experiments.coldstart
# Cold start (section VIII-D): facility 0 joins at round `join-round`; before that it gets
# no message. Each round is one day of operation: its local history grows by one day per
# round (up to the 10-day window). Its per-round closed-loop evaluation is the curve.
title: "Cold start"
methods: [hierfedcea, fedavg, local]
overrides:
  coldstart.facility: 0
  coldstart.join-round: 41
  coldstart.days-per-round: 1.0
analysis:
  fraction: 0.85
profiles:
  quick:
    overrides:
      coldstart.join-round: 4
  full:   # 5 seeds (the paper's); the curve is the per-round evaluation, the final evaluation is not used
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 6.0
      eval.final-days: 1.0
