# @package _global_
# Hyper-parameter search with Optuna (TPE): python -m pico_lab hparams_search=pico_optuna model=pico ...
# Each trial returns the class-mean `optimized_metric` from its metrics.json.
defaults:
  - override /hydra/sweeper: optuna

optimized_metric: O-AUROC

hydra:
  mode: MULTIRUN
  sweeper:
    direction: maximize
    n_trials: 12
    n_jobs: 1
    study_name: pico_hparams
    storage: null
    sampler:
      _target_: optuna.samplers.TPESampler
      seed: ${seed}
    params:
      optimizer.lr: interval(0.0001, 0.003)
      optimizer.weight_decay: choice(0.0, 0.0001, 0.001)
      # add model-specific ones on the command line, e.g.
      # +hydra.sweeper.params.model.losses.dir.weight="choice(0.05,0.1,0.2)"
