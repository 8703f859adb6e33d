# @package _global_
# Our Dinomaly against anomalib 2.7's (model=anomalib_dinomaly, the `bench` extra) on the same work: unified
# training on PiCo-Sim, the same batches of 16 images, 800 steps, one precision, each under its own recipe
# (protocol=official: Dinomaly's for ours, anomalib's TRAINING_CONFIG for anomalib's), 3 seeds, both scored by
# our evaluator from their maps and scores; then dinomaly_vs_anomalib.{md,csv,tex} in the sweep dir.
#   python -m pico_lab +experiment=dinomaly_vs_anomalib hydra.sweep.dir=outputs/reference/dinomaly_vs_anomalib
defaults:
  - override /data: pico_sim
  - override /protocol: official
  - override /model: dinomaly
  - _self_

experiment_name: dinomaly_vs_anomalib
data:
  image_size: 224
trainer:
  max_epochs: -1
  max_steps: 800

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2  # seeds outermost: a stopped sweep leaves complete pairs
      model: dinomaly,anomalib_dinomaly
  callbacks:
    table:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: dinomaly_vs_anomalib
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: model
      method_order: [anomalib_dinomaly, dinomaly]
      labels: {anomalib_dinomaly: "anomalib 2.7 Dinomaly", dinomaly: "Dinomaly (ours)"}
      reference: anomalib_dinomaly
      target: dinomaly
      interval: t95
      digits: 1
      caption: "Dinomaly, ours vs anomalib 2.7 on the same data and budget (800 steps x 16 images), O-AUROC/I-AUROC/AUPRO in %, mean over 3 seeds"
