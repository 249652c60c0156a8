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

# num_server_rounds, training.lr and training.local_steps come from the protocol group
# (paper: 100, 0.01, 5); set them here or on the command line to override.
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
