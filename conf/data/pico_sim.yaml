# PiCo-Sim, the embedded default data set: rendered on first use (MuJoCo, CPU) into
# ${paths.data_dir}/pico_sim_<name>_<confighash>/ in M2AD layout, then read with the M2AD reader.
# Size presets: data/sim=small (default) | data/sim=full.
defaults:
  - sim: small
  - _self_

_target_: pico_lab.data.pico_sim.PicoSimDataModule
data_dir: ${paths.data_dir}
render_processes: auto  # parallel render processes if the set must be made: auto = one per core, or an int
                        # (same bytes for any value)
categories: null        # null = every class of the set (unified); [Cube] = class-separated
views: null             # e.g. [A000, A060] to use a subset
illuminations: null     # e.g. [I01]
train_illuminations: null    # an illumination shift (set both, data.illuminations null): train, val, pairs and
heldout_illuminations: null  # every fit read the training lights only; test = test objects under both lists
image_size: 224         # model input size (224 for ViTs: the default PiCo; 256 for CNNs)
mask_size: 256          # evaluation size of masks (nearest)
batch_size: 16           # images per optimiser step, partners included: 8 anchors + 8 distinct partners (pairs),
                         # Dinomaly's batch 16; every method reads all 16
eval_batch_size: 32      # validation / test batch (null = batch_size): larger batches amortise the bf16
                        # weight casts of autocast on CPU (README "Performance")
num_workers: 2
pin_memory: false
val_fraction: 0.1       # of each class's training objects (never test objects)
val_seed: 0
shuffle_seed: ${seed}   # train order = f(seed, epoch): exact mid-epoch resume
pairs: mixed            # null | illumination | view | mixed: each training image comes with a partner of
                        # the same object under another light or view (DIR, Retinex); pipelines train on both
train_ratio: 0.6        # M2AD's official split
split_seed: 42
verify: full            # none | header | full (decode every image the split reads, at setup)
require_masks: false
on_error: raise         # raise | skip (skip unusable files, log counts)
