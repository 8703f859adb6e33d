data:
  sim:
    name: small
    categories:
    - Cube
    - Dice
    - Ring
    - Tube
    - Holder
    - Car
    good_objects: 30
    ng_objects: 18
    views:
    - 0
    - 60
    - 120
    - 180
    - 240
    - 300
    illuminations:
    - I01
    - I04
    - I07
    - I10
    seed: 0
    image_size: 256
    shadow_size: 1024
    view_tilt_deg: 1.5
    scale_jitter: 0.06
    color_jitter: 0.08
    color_variants: 1
    grasp_yaw_deg: 6.0
    grasp_tilt_deg: 4.0
    min_mask_pixels: 12
    min_visible_pixels: 200
    defect_retries: 8
    png_compression: 1
    gl_backend: egl
    defects:
      scratch_length_mm:
      - 20.0
      - 32.0
      scratch_width_mm:
      - 2.0
      - 3.0
      crack_length_mm:
      - 20.0
      - 34.0
      crack_width_mm:
      - 1.6
      - 2.4
      stain_radius_mm:
      - 8.0
      - 12.0
      bump_radius_mm:
      - 7.0
      - 10.0
      bump_height_mm:
      - 3.0
      - 5.0
    cell: {}
    ik: {}
  _target_: pico_lab.data.pico_sim.PicoSimDataModule
  data_dir: ${paths.data_dir}
  render_processes: auto
  categories: null
  views: null
  illuminations: null
  train_illuminations:
  - I01
  - I10
  heldout_illuminations:
  - I04
  - I07
  image_size: 224
  mask_size: 256
  batch_size: 16
  eval_batch_size: 32
  num_workers: 2
  pin_memory: false
  val_fraction: 0.1
  val_seed: 0
  shuffle_seed: ${seed}
  pairs: mixed
  train_ratio: 0.6
  split_seed: 42
  verify: full
  require_masks: false
  on_error: raise
protocol_name: uniform
optimizer:
  _target_: torch.optim.AdamW
  _partial_: true
  lr: 0.001
  betas:
  - 0.9
  - 0.999
  weight_decay: 0.0001
scheduler:
  _target_: pico_lab.models.schedules.warm_cosine
  _partial_: true
  total_steps: null
  warmup_fraction: 0.0
  final_ratio: 0.1
module:
  gradient_clip_norm: null
  threshold_quantile: 0.99
model:
  backbone:
    precision: fp32
    _target_: pico_lab.backbones.imgfocus.Dinov2ViTS14ImgFocus
    layers:
    - 2
    - 3
    - 4
    - 5
    - 6
    - 7
    - 8
    - 9
    cache_dir: ${paths.cache_dir}
    pos_interpolation_offset: 0.0
    pos_interpolation_antialias: false
  photometric:
    _target_: pico_lab.models.stages.IdentityStage
  bottleneck:
    _target_: baselines.dinomaly.stages.NoisyBottleneckMLP
    dim: 384
    expansion: 4
    dropout: 0.2
  decoder:
    _target_: baselines.dinomaly.stages.LinearAttentionDecoder
    dim: 384
    depth: 8
    heads: 6
    mlp_ratio: 4.0
    qkv_bias: true
  losses:
    cosine:
      _target_: plugins.losses.global_cosine_hm.GlobalCosineHardMining
      weight: 1.0
      p_final: 0.9
      ramp_fraction: 0.1
      easy_factor: 0.1
  _target_: pico_lab.models.pipeline.CanonicalizationPipeline
  encoder_groups:
  - - 0
    - 1
    - 2
    - 3
  - - 4
    - 5
    - 6
    - 7
  decoder_groups:
  - - 0
    - 1
    - 2
    - 3
  - - 4
    - 5
    - 6
    - 7
  score_fraction: 0.01
  blur_sigma: 4.0
  feature_cache: true
  cache_storage: file
  input_size: 224
trainer:
  _target_: lightning.Trainer
  accelerator: cpu
  devices: 1
  max_epochs: -1
  max_steps: 800
  limit_train_batches: null
  limit_val_batches: null
  limit_test_batches: null
  check_val_every_n_epoch: null
  val_check_interval: 1000000000
  gradient_clip_val: null
  deterministic: true
  log_every_n_steps: 10
  num_sanity_val_steps: 0
  enable_model_summary: false
  default_root_dir: ${paths.output_dir}
  plugins:
  - _target_: pico_lab.models.checkpoint_io.AtomicCheckpointIO
  precision: 32
logger:
  csv:
    _target_: lightning.pytorch.loggers.CSVLogger
    save_dir: ${paths.output_dir}
    name: logs
    version: ''
callbacks:
  model_checkpoint:
    _target_: lightning.pytorch.callbacks.ModelCheckpoint
    dirpath: ${paths.output_dir}/checkpoints
    filename: epoch{epoch:03d}
    auto_insert_metric_name: false
    save_last: true
    save_top_k: 0
    every_n_train_steps: 50
  progress_bar:
    _target_: pico_lab.progress.TerminalProgressBar
  progress_log:
    _target_: pico_lab.progress.ProgressLog
    every_n_steps: 25
    every_n_batches: 20
  evaluator:
    _target_: pico_lab.evaluation.evaluator.Evaluator
    output_dir: ${paths.output_dir}
    sigma: 0.0
    map_dtype: float16
    pixel: true
    legacy_aupro: true
    per_image: true
    fpr_limit: 0.3
    legacy_steps: 200
    connectivity: 2
    object_reduction: mean
    bootstrap_samples: 1000
    confidence: 0.95
    seed: ${seed}
    figures: true
  map_regions:
    _target_: pico_lab.reports.map_regions.MapRegions
    dark_luma: 20
    saturated_luma: 250
    chunk: 64
paths:
  root_dir: ${pico_lab_home:}
  outputs_dir: ${paths.root_dir}/outputs
  data_dir: ${paths.root_dir}/data
  cache_dir: ${oc.env:PICO_LAB_CACHE,${oc.env:HOME}/.cache/pico_lab}
  output_dir: ${hydra:runtime.output_dir}
task: train
experiment_name: light_shift
seed: 2
ckpt: null
optimized_metric: null
resume: true
estimate: auto
reuse:
  from: []
  ignore:
  - experiment_name
  - ablation_variant
input: null
category: null
predict_batch_size: 16
run: null
bench:
  suites: []
  repeats: 5
  min_repeats: 2
  spread: 0.05
  rounds: 3
  calls_per_round: 1
  baseline_batches: 2
  baseline_repeats: 3
  train_batches: 2
  active_cases: 4
  memory_steps: 8
  memory_test_batches: 2
  roofline:
    models:
    - pico
    - dinomaly
    profile_below: 0.6
    top_operators: 6
  patchcore:
    train_images: 16
    test_images: 8
  training_scale:
    base_batches: 1
    batch_size: 8
    data_size: 224
    data_multiples:
    - 1
    - 2
    - 4
    sizes:
    - 224
    - 448
    token_batches: 1
    token_batch_size: 2
