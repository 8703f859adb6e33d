# @package _global_
# Paper Table 1 as one command: {PatchCore, PiCo, Dinomaly, RD++, MSFlow, INP-Former} x 3 seeds on PiCo-Sim under
# the uniform protocol (paper §4.1), unified (one model for all classes), one fixed per-run budget;
# then baselines.{md,csv,tex} (per class O-AUROC/I-AUROC/AUPRO, class mean with its interval over
# seeds, improvement of PiCo vs Dinomaly, per-seed class means, a per-defect-type block), baselines_long.csv and
# baselines_claims.{md,csv,tex} (the paper's claims, paired by seed) in the sweep dir.
#   python -m pico_lab +experiment=baselines
#   python -m pico_lab +experiment=baselines protocol=official            # each method's own schedule
#   python -m pico_lab +experiment=baselines 'data.categories=[Cube],[Dice],[Ring],[Tube],[Holder],[Car]'
#        # class-separated: one model per class (list every class of the set), merged into one table
defaults:
  - override /data: pico_sim
  - override /protocol: uniform   # the paper's protocol (the main job's own is protocol=main)
  - override /model: pico
  - _self_

experiment_name: baselines
data:
  image_size: 224          # one input size for every method (ViTs need a multiple of 14); CNN methods
                           # can resize internally with model.input_size=256 (their M2AD setting)
trainer:
  max_epochs: -1
  max_steps: 800           # the reference budget (README "Amendment (2026-12-15)": Dinomaly's learning curve,
                           # capped at a 25-min job on 2 CPU cores)

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2            # outermost: a stopped sweep leaves whole seeds (resumable into a fixed hydra.sweep.dir)
      model: patchcore,dinomaly,pico,rdpp,msflow,inpformer   # PatchCore: training-free reference
  callbacks:
    table:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: baselines
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: model
      method_order: [patchcore, dinomaly, rdpp, msflow, inpformer, pico]
      reference: dinomaly
      target: pico
      interval: t95
      digits: 1
      caption: "Method comparison (paper Table 1 layout): O-AUROC/I-AUROC/AUPRO in %, mean over seeds"
      claims:   # baselines_claims.{md,csv,tex}: paired per-seed differences, verdict (pico_lab/reports/claims.py)
        - {target: pico, reference: dinomaly, metric: O-AUROC, margin: 0.0, source: "Table 1: PiCo above Dinomaly"}
        - {target: pico, reference: dinomaly, metric: O-AUROC, margin: 3.7, source: "Table 1 / abstract: +3.7 O-AUROC"}
        - {target: pico, reference: dinomaly, metric: I-AUROC, margin: 2.7, source: "Table 1: +2.7 I-AUROC"}
        - {target: pico, reference: dinomaly, metric: AUPRO, margin: 6.5, source: "Table 1: +6.5 AUPRO"}
