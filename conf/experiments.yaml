# Composed by `hierfedcea-experiments` (hierfedcea.experiments.cli):
#   hierfedcea-experiments experiment=table2 profile=full
#   hierfedcea-experiments experiment=all profile=quick        # the CI smoke test
# `experiment` picks conf/experiment/<name>.yaml (`all` = every experiment); `profile` picks a
# block below, merged under each experiment's own `profiles.<profile>` block. Job overrides
# are flat run-config keys (see hierfedcea.config.to_run_config), validated when the jobs
# are planned.
defaults:
  - _self_
  - experiment: all

profile: quick
output_dir: outputs/experiments/${profile}
run: true              # run the jobs that are not done yet (false: only summarise)
summarize: true        # write summary/*.csv|json and img/*.png from the outputs
report: true           # write report/results.md beside them (docs: hierfedcea-report)
resume: true           # reuse finished jobs of an earlier invocation (same configuration)
echo: true             # progress: one line per round, a per-job table every 10 rounds
max_jobs_per_run: 64   # federated jobs multiplexed in one `flwr run`
pooled_workers: 2      # processes of the pooled baselines (Centralized, Current-TL)
engine: flwr           # flwr: Flower's simulation engine; inprocess: same ServerApp, no Ray
rerun: []              # experiments whose jobs run again even if finished, e.g. [table2]

# Protocols (issue 10): every experiment runs under each, crossed with its methods, variants,
# grid and seeds; name -> flat run-config overrides, applied over the experiment's overrides
# and under its methods and variants (hierfedcea.experiments.spec). A profile (or an
# experiment) picks some with `select_protocols: [...]` and may change one in its own
# `protocols:` block. Jobs that resolve to the same configuration are run once.
# The protocols are the run config's own key `protocol` (docs/protocol.md): every part of
# the credible protocol (labels, on-policy data, features, budget, refinement rule) follows
# from it. An experiment's explicit keys (e.g. its num-server-rounds) still win over the
# protocol's values of those keys.
protocols:
  paper: {protocol: paper}
  credible: {protocol: credible}

# Controls the experiment configs reference by interpolation (${controls.<name>}), each
# defined here once.
controls:
  # The clip-only control: DP-SGD's per-example clipping and Poisson sampling, no noise, no
  # ledger and no epsilon (privacy.mode clip-only, PrivacyConfig.clip_only; Local-Only and the
  # pooled baselines clip in it too).
  clip_only:
    privacy.mode: clip-only
  # HierFedCEA's refinement variant beside the paper's rule (ablations): ours, not the
  # paper's (docs/protocol.md): smoothed similarity, hysteresis, handoff for movers.
  refine_variant:
    strategy: hierfedcea
    aggregation.refinement: smoothed

profiles:
  # CI smoke test: everything end to end on a small fleet, in a few minutes, both protocols.
  quick:
    seeds: [0]
    overrides:
      num-facilities: 8
      num-server-rounds: 8
      eval.round-hours: 6.0
      eval.final-days: 2.0
      eval.final-start-day: 10
  # The reproduction: the paper's fleet (30 facilities), T = 100 rounds, 5 seeds; every
  # experiment's own full block states its seeds, rounds and evaluation horizons.
  full:
    seeds: [0, 1, 2, 3, 4]
    overrides:
      num-facilities: 30
      num-server-rounds: 100
      eval.round-hours: 6.0
      eval.final-days: 180.0
      eval.final-start-day: 10

hydra:
  run:
    dir: ${output_dir}/hydra/${now:%Y%m%d-%H%M%S}
  job:
    chdir: false
