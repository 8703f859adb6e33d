_target_: lightning.Trainer
accelerator: cpu
devices: 1
max_epochs: 1
max_steps: -1
limit_train_batches: null
limit_val_batches: null
limit_test_batches: null
# Validation runs once, after training (task=train: the threshold and validation loss, on the final weights):
# a fixed-budget run gains nothing from validating every epoch, and each pass costs ~1 min here (~20 % of an
# 800-step run). For a validation curve during training set e.g. trainer.val_check_interval=200 (steps).
check_val_every_n_epoch: null
val_check_interval: 1000000000
gradient_clip_val: null
# precision: set by the run's `precision=` (conf/precision/trainer/: 32 | bf16-mixed)
deterministic: true     # torch.use_deterministic_algorithms: reruns give identical metrics
log_every_n_steps: 10
num_sanity_val_steps: 0
enable_model_summary: false
default_root_dir: ${paths.output_dir}
plugins:
  - _target_: pico_lab.models.checkpoint_io.AtomicCheckpointIO
