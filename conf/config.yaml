# Composed by `hierfedcea-run` (python -m hierfedcea.experiments.run).
# Every key is validated against the structured schema hierfedcea.config.HydraConfig.
defaults:
  - hydra_schema
  - strategy: hierfedcea
  - fleet: full
  - training: paper
  - privacy: paper
  - protocol: paper
  - _self_

num_server_rounds: 100
seed: 0
output_dir: ""

hydra:
  run:
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}-${strategy.name}-seed${seed}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}-${strategy.name}-seed${seed}
  job:
    chdir: false
