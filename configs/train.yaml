# Training config: the schema is rl_prior.config.TrainConfig (one line of doc per field there).
# Pick the ablation row with experiment=<name> (configs/experiment/); override any field on the command line.
defaults:
  - train_schema
  - data/sumo: null  # a named SUMO source, e.g. data/sumo=uncalibrated (NAMED_CONFIGS); none: calibrated_drivers
  - experiment: reinforce_reach_route
  - _self_

hydra:
  run:
    dir: ${run_dir}/hydra
  output_subdir: null
  job:
    chdir: false
