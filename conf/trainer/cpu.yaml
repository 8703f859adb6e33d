_target_: lightning.Trainer
accelerator: cpu
devices: 1
max_epochs: 1
max_steps: -1
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
val_check_interval: null
gradient_clip_val: null
precision: 32-true
deterministic: true     # torch.use_deterministic_algorithms: reruns give identical metrics
log_every_n_steps: 10
num_sanity_val_steps: 0
enable_model_summary: false
default_root_dir: ${paths.output_dir}
plugins:
  - _target_: pico_lab.models.checkpoint_io.AtomicCheckpointIO
