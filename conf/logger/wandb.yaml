# Offline by default (our machines have no network); `logger.wandb.offline=false` to sync.
wandb:
  _target_: lightning.pytorch.loggers.WandbLogger
  project: pico-lab
  name: ${experiment_name}
  save_dir: ${paths.output_dir}
  offline: true
  log_model: false
