model_checkpoint:
  _target_: lightning.pytorch.callbacks.ModelCheckpoint
  dirpath: ${paths.output_dir}/checkpoints
  filename: "epoch{epoch:03d}"
  auto_insert_metric_name: false
  save_last: true
  save_top_k: 0
progress_bar:
  _target_: lightning.pytorch.callbacks.RichProgressBar
evaluator:
  _target_: pico_lab.evaluation.evaluator.Evaluator
  output_dir: ${paths.output_dir}
