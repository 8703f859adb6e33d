# @package _global_
# A few real training steps of the toy model on the in-memory synthetic data.
defaults:
  - override /data: synthetic
  - override /model: toy

experiment_name: smoke
trainer:
  max_epochs: 2
  max_steps: -1
  precision: 32-true
  log_every_n_steps: 1
