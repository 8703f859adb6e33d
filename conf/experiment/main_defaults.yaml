# @package _global_
# The grid the main job's defaults are chosen from (README "The main job's defaults", declared before it was
# run): PiCo at the main job's 200 steps, seed 0, learning rate x schedule; the choice is the lowest
# validation loss (`validation.loss` in each job's metrics.json), never a test metric.
#   python -m pico_lab +experiment=main_defaults hydra.sweep.dir=outputs/reference/main_defaults
defaults:
  - override /data: pico_sim
  - override /protocol: uniform   # the paper's protocol (the main job's own is protocol=main)
  - override /model: pico
  - _self_

experiment_name: main_defaults

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      optimizer.lr: 5.0e-4,1.0e-3,2.0e-3
      +schedule: cosine,wsd
  callbacks:
    table:
      _target_: pico_lab.reports.sweep_table.SweepTable
      name: main_defaults
      row_key: overrides
      metrics: [validation.loss, O-AUROC, I-AUROC, AUPRO]
