# Primary config of `python -m pico_lab`. Groups: see README "Config groups".
# `experiment` is deliberately absent from this list so that `+experiment=NAME` works.
defaults:
  - data: pico_sim        # the embedded MuJoCo data set (rendered on first use)
  # main (the main job's lr and schedule, chosen by validation loss) | uniform (paper §4.1, the tables) |
  # official (each method's published schedule). Listed before `model`: Hydra resolves the defaults-list
  # interpolation in protocol/official.yaml against later entries.
  - protocol: main
  - model: pico
  - trainer: cpu
  # auto (bf16 where the hardware runs it natively, else fp32) | fp32 | bf16: the chosen value, never `auto`, lands in
  # the config. After `model` (Hydra walks a defaults list from its end, so conf/backbone/*.yaml's interpolation
  # sees this choice) and after `trainer` (whose precision the next line sets).
  - precision: auto
  - precision/trainer@trainer: ${pico_lab_precision:${oc.select:precision,auto},${oc.select:trainer,cpu}}
  - logger: csv
  - callbacks: default
  - paths: default
  - hydra: default
  - _self_
  - optional hparams_search: null   # e.g. hparams_search=pico_optuna (Optuna sweeper); after _self_

hydra:
  searchpath: ${pico_lab_plugin_configs:}   # the conf/ package of every installed plugin (README "Writing a plugin")

# The main job's budget (python -m pico_lab): fixed optimiser steps (200 x 16 images, 1.4 epochs of the
# small set: what fits the 10-minute bound on 2 CPU cores), at the precision `precision=` chose.
trainer:
  max_epochs: -1
  max_steps: 200

task: train            # train | test | list | bench | make_data | active | report | predict | export
experiment_name: default
seed: 0
ckpt: null             # checkpoint path (task=test | predict | export | active; resume for task=train)
optimized_metric: null # a metric name: sweeps (Optuna) optimise its class mean from metrics.json
resume: false          # task=train: continue the newest unfinished run of this experiment
estimate: auto         # task=train: first log each phase's expected time (pico_lab/phase_estimate.py); auto: not
                       # where measuring would run over a tenth of the run's batches; true: always; false: never
reuse:                 # sweep jobs: copy a finished job of these sweep dirs whose config equals this job's
  from: []             # e.g. [outputs/reference/baselines] (ablation (d) = the comparison's PiCo job); see pico_lab/reuse.py
  ignore: [experiment_name, ablation_variant]   # label keys, compared neither way
input: null            # task=predict: an image file or a folder of images
category: null         # task=predict | export: the class of the images (models with per-class memory banks: PatchCore)
predict_batch_size: 16 # task=predict: images per forward pass
run: null              # task=report: a run or sweep directory

module:                # arguments of pico_lab.models.module.AnomalyModule besides the model
  threshold_quantile: 0.99

bench:
  suites: []           # empty: every registered suite
  # Adaptive repeats (pico_lab/bench/timing.py): a measurement takes at least min_repeats timed rounds and stops
  # once its fastest min_repeats agree within `spread` (slowest/fastest - 1), after `repeats` rounds at the latest;
  # rows report `rounds` and `spread_%`.
  repeats: 5           # most timed rounds per measurement
  min_repeats: 2        # 2 agreeing rounds (medians: 3; the roofline's GEMMs: 5)
  spread: 0.05
  rounds: 3            # most interleaved rounds of the side-by-side medians (training vs anomalib, patchcore)
  calls_per_round: 1   # suite inference: calls of each compared function per interleaved round (224 px)
  baseline_batches: 2  # suite baselines: batches of 8 per timed pass of each model
  baseline_repeats: 3  # ... most passes
  train_batches: 2     # suite training: batches of 8 per timed epoch
  active_cases: 4      # suite active: sim-arm cases timed
  memory_steps: 8      # suite memory: a child run of the default config, this many training steps ...
  memory_test_batches: 2   # ... and validation and test batches each (a lower bound of the main job's peak)
  roofline:            # suite roofline: FLOPs / time of each phase as a fraction of this run's dense GEMM rate
    models: [pico, dinomaly]
    profile_below: 0.6   # rows under this fraction list their top operators (self CPU time) in bench.md
    top_operators: 6
  patchcore:           # suite patchcore: fit + inference of ours and anomalib's on one class of random images
    train_images: 16     # 16 x 784 patches (32: anomalib's coreset takes ~25-35 s per round; 64: ~100 s)
    test_images: 8
  training_scale:      # suite training_scale: training cost vs data and vs tokens, LA3 vs softmax decoder
    base_batches: 1    # 1x data = base_batches batches of batch_size images at data_size px
    batch_size: 8
    data_size: 224
    data_multiples: [1, 2, 4]
    sizes: [224, 448]  # training step per image at these sizes (448 px: 4x the tokens of 224)
    token_batches: 1
    token_batch_size: 2
