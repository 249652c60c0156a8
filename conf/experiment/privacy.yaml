# @package experiments.privacy
# Privacy-utility sweep (section VIII-C). Epsilon is the JOINT record-level guarantee of
# everything a facility releases (both shared tiers, and the noised local tier) at
# delta = 1e-5 over the planned rounds, calibrated before training and split equally over
# the tiers' inverse noise variance; epsilon = inf is privacy.mode = none. The clip-only
# control (the same clipping and sampling, no noise) is the reference of the noise's own
# cost at every epsilon.
title: "Privacy-utility sweep"
methods: [hierfedcea]
variants:
  eps1: {privacy.target-epsilon-joint: 1.0}
  eps2: {privacy.target-epsilon-joint: 2.0}
  eps4: {privacy.target-epsilon-joint: 4.0}
  eps8: {privacy.target-epsilon-joint: 8.0}
  eps16: {privacy.target-epsilon-joint: 16.0}
  epsinf: {privacy.mode: none}
  clip-only: ${controls.clip_only}
analysis:
  clip-variant: clip-only
profiles:
  full:   # 5 seeds (the paper's), 30-day final evaluation, no per-round evaluation (3-hour budget)
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 0.0
      eval.final-days: 30.0
