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
# ONE-PLACE SWITCH (testbed branch): once the run config has the key `protocol`, this block is
#   paper: {protocol: paper}
#   credible: {protocol: credible}
protocols:
  paper: {}
  # STAND-IN until `protocol: credible` exists: only a larger training budget (E, lr), one
  # part of the credible protocol; the report prints these overrides beside the name.
  credible:
    training.local-steps: 20
    training.lr: 0.05

# Controls the experiment configs reference by interpolation (${controls.<name>}), each
# defined here once.
controls:
  # The clip-only control: DP-SGD's per-example clipping and Poisson sampling, no noise
  # (PrivacyConfig.clip_only; Local-Only and the pooled baselines clip in it too).
  # ONE-PLACE SWITCH (privacy branch): once the privacy config has its clip-only mode, this is
  #   {privacy.mode: clip}   (and PrivacyConfig.clip_only must accept that mode)
  clip_only:
    privacy.mode: sample
    privacy.noise-global: 0.0
    privacy.noise-cluster: 0.0
    privacy.noise-local: 0.0
  # HierFedCEA's refinement variant beside the paper's rule (ablations).
  # ONE-PLACE SWITCH (testbed branch): the variant's own key, e.g.
  #   {strategy: hierfedcea, aggregation.refine-rule: <the variant>}
  # STAND-IN until then: a higher refinement threshold (a margin before a facility moves).
  refine_variant:
    strategy: hierfedcea
    aggregation.tau: 0.3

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
