model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 0
  every_n_train_steps: 50    # last.ckpt mid-epoch too, so a killed run resumes where it was
progress_bar:           # Lightning's rich bar in a terminal; none when output is redirected (see progress_log)
  _target_: pico_lab.progress.TerminalProgressBar
progress_log:           # plain lines in the terminal and in __main__.log: step/max, loss, it/s, ETA; test images
  _target_: pico_lab.progress.ProgressLog
  every_n_steps: 25
  every_n_batches: 20
evaluator:              # metrics.json, metrics_per_class.{csv,md}, predictions/ (README "Evaluation")
  _target_: pico_lab.evaluation.evaluator.Evaluator
  output_dir: ${paths.output_dir}
  sigma: 0.0             # Gaussian on maps before scoring; 0: models' scorers already smooth (sigma 4)
  map_dtype: float16     # how predictions/maps.npy stores maps
  pixel: true            # P-AUROC, AUPRO (fused views) and pixel-level metrics
  legacy_aupro: true     # also M2AD's official 200-threshold AUPRO, to compare with published numbers
  per_image: true        # image-/pixel-level metrics without view fusion
  fpr_limit: 0.3         # AUPRO integration limit (normalised by it)
  legacy_steps: 200
  connectivity: 2        # defect regions: 2 = 8-neighbourhood (skimage/MVTec), 1 = 4-neighbourhood
  object_reduction: mean # object score from image scores: mean | geometric
  bootstrap_samples: 1000  # 95 % intervals: objects for O-AUROC, views for I-AUROC (0: off)
  confidence: 0.95
  seed: ${seed}
  figures: true          # qualitative.png, roc.png from the predictions (pico_lab/reports/run_figures.py)
map_regions:            # map_regions.csv where the run holds lights out: map by region (pico_lab/reports/map_regions.py)
  _target_: pico_lab.reports.map_regions.MapRegions
  dark_luma: 20          # dark: 8-bit luma (BT.601) below this, outside the defect mask
  saturated_luma: 250    # saturated: luma at or above this, outside the mask
  chunk: 64              # images read at a time
