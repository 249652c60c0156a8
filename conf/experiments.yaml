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

profiles:
  # CI smoke test: everything end to end on a small fleet, in a few minutes.
  quick:
    seeds: [0]
    overrides:
      num-facilities: 8
      num-server-rounds: 8
      eval.round-hours: 6.0
      eval.final-days: 2.0
      eval.final-start-day: 10
  # The reproduction: the paper's fleet (30 facilities), T = 100 rounds, 5 seeds.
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
