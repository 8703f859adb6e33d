# @package _global_
# Pre-registered illumination shift: every method x 3 seeds trained, validated and calibrated under the training
# lights only (I01 soft fill, I10 coloured mix) and tested once on the test objects under the training lights AND
# the held-out lights (I04 hard shadow spot, I07 specular glare), on the frozen `small` set as it is. The split is
# fixed before any result is seen; do not tune it.
#   python -m pico_lab +experiment=light_shift
#   python -m pico_lab +experiment=light_shift hydra.sweep.dir=DIR resume=true seed=0 +method=patchcore   # one job
defaults:
  - override /data: pico_sim
  - override /protocol: uniform   # the paper's protocol (§4.1): one schedule for every method
  - override /precision: fp32     # every job in fp32, also where bf16 is native (one numeric setting for all)
  - _self_

experiment_name: light_shift
data:
  train_illuminations: [I01, I10]   # train, validation (the image threshold), pairs, Stage I, banks, statistics
  heldout_illuminations: [I04, I07] # read only by the test pass, with the training lights
  image_size: 224                   # one input size for every method, as +experiment=baselines
  batch_size: 16                    # images per optimiser step, partners included
trainer:
  max_epochs: -1
  max_steps: 800                    # the reference budget of the baselines and ablation sweeps

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2                   # outermost: a stopped sweep leaves whole seeds (resumable into a fixed hydra.sweep.dir)
      +method: patchcore,dinomaly,pico_full,pico_no_stage1,msflow   # conf/method/: model (+ ablation variant)
  # The sweep's tables (pico_lab/reports/comparison_table.py), from each job's metrics.json blocks
  # (pico_lab/evaluation/evaluate.py): light_shift.{md,csv,tex} (held-out lights) with light_shift_claims.*,
  # light_shift_in_distribution.* (training lights), light_shift_per_illumination.* (one row per light); each with
  # its _long.csv; and the figure light_shift_maps.png (pico_lab/reports/light_shift_figure.py). Labels and claims
  # are fixed before any result is seen.
  callbacks:
    shifted:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: light_shift
      block: shifted               # the test rows under the held-out lights, views fused over those lights
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: method         # the job's +method choice
      method_order: [patchcore, dinomaly, msflow, pico_no_stage1, pico_full]
      labels: &labels
        patchcore: PatchCore
        dinomaly: Dinomaly
        pico_full: PiCo (d) full
        pico_no_stage1: PiCo (f) − Stage I
        msflow: MSFlow
      reference: pico_no_stage1
      target: pico_full
      interval: t95
      digits: 1
      caption: "Illumination shift, held-out lights (I04, I07): O-AUROC/I-AUROC/AUPRO in %, mean over seeds"
      claims:   # light_shift_claims.{md,csv,tex}: paired per seed, 95 % t-interval over seeds, margin 0
        - {target: pico_full, reference: pico_no_stage1, metric: O-AUROC, margin: 0.0, block: shifted,
           source: "C1 (pre-registered): Stage I helps under held-out light"}
        - {target: pico_full, reference: pico_no_stage1, metric: O-AUROC, margin: 0.0, block: shifted,
           minus_block: in_distribution,
           source: "C2 (pre-registered): Stage I shrinks the drop from training to held-out light"}
        - {target: pico_full, reference: dinomaly, metric: O-AUROC, margin: 0.0, block: shifted,
           minus_block: in_distribution,
           source: "C3 (pre-registered): PiCo drops less than Dinomaly under held-out light"}
        - {target: pico_full, reference: dinomaly, metric: O-AUROC, margin: 0.0, block: shifted,
           source: "C4 (pre-registered): PiCo above Dinomaly under held-out light"}
    in_distribution:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: light_shift_in_distribution
      block: in_distribution       # the test rows under the training lights, views fused over those lights
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: method
      method_order: [patchcore, dinomaly, msflow, pico_no_stage1, pico_full]
      labels: *labels
      reference: pico_no_stage1
      target: pico_full
      interval: t95
      digits: 1
      caption: "Illumination shift, training lights (I01, I10): O-AUROC/I-AUROC/AUPRO in %, mean over seeds"
    per_illumination:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: light_shift_per_illumination
      rows: illuminations          # one row per light: class mean under that light alone, mean over seeds
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: method
      method_order: [patchcore, dinomaly, msflow, pico_no_stage1, pico_full]
      labels: *labels
      reference: pico_no_stage1
      target: pico_full
      digits: 1
      caption: "Illumination shift per light: class-mean O-AUROC/I-AUROC/AUPRO in %, mean over seeds"
    maps_figure:   # light_shift_maps.png: fixed NG views under every light, each method's maps (rule: its docstring)
      _target_: pico_lab.reports.light_shift_figure.LightShiftFigure
      name: light_shift_maps
      method_group: method
      method_order: [patchcore, dinomaly, msflow, pico_no_stage1, pico_full]
      labels: *labels
      example_light: I01           # the examples: per class the NG image with the largest defect under this light
      image_lights: [I01, I04, I07]
      map_lights: null             # null: every light of the split
      max_bytes: 300000
      panel_pixels: 64             # the panels kept in light_shift_maps.npz, so the figure outlives predictions/
