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
    # <strategy>-seed<seed>; a multiplexed run: what it crosses (fedavg+hierfedcea-seeds0-4)
    dir: outputs/hydra/${now:%Y-%m-%d}/${now:%H-%M-%S}-${hfc_run_name:${strategy.name},${seed},${launch.multiplex_strategies},${launch.multiplex_seeds}}
  sweep:
    dir: multirun/${now:%Y-%m-%d}/${now:%H-%M-%S}
    subdir: ${hydra.job.num}-${hfc_run_name:${strategy.name},${seed},${launch.multiplex_strategies},${launch.multiplex_seeds}}
  job:
    chdir: false
  help:
    app_name: hierfedcea-run
    header: |-
      hierfedcea-run: one federated run through Flower's simulation engine (flwr run on a
      private SuperLink it starts and stops), configured with Hydra. Examples:
        hierfedcea-run fleet.num_facilities=10 num_server_rounds=20
        hierfedcea-run strategy=fedavg seed=3
        hierfedcea-run -m strategy=fedavg,hierfedcea seed=0,1,2     # 6 Flower runs
        hierfedcea-run launch.multiplex_seeds=[0,1,2]                # 3 jobs in one Flower run
    footer: |-
      Outputs go to outputs/hydra/<date>/<time>-<name>/ (output_dir=... to choose); every run
      ends with a summary and writes summary.png there. The paper's experiments have their
      own command: hierfedcea-experiments --help.
    # Hydra's default template, with the groups of this command only (conf/experiment/ is
    # hierfedcea-experiments')
    template: |-
      ${hydra.help.header}

      == Configuration groups ==
      Compose your configuration from those groups (group=option)

      ${hfc_run_groups:}

      == Config ==
      Override anything in the config (foo.bar=value)

      $CONFIG

      ${hydra.help.footer}
