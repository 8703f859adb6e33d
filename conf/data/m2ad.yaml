# Any M2AD-layout root (the real benchmark: python -m pico_lab data=m2ad data.root=/data/M2AD_256).
_target_: pico_lab.data.m2ad.M2ADDataModule
root: ${paths.data_dir}/M2AD_256   # <root>/<Class>/{Good,NG,GT}/<object>/A000_I01.png (checked at setup)
categories: null        # null = every class directory (unified); [Cube] = class-separated
views: null             # e.g. [A000, A030]
illuminations: null     # e.g. [I01, I05]
train_illuminations: null    # an illumination shift (set both, data.illuminations null): train, val, pairs and
heldout_illuminations: null  # every fit read the training lights only; test = test objects under both lists
image_size: 256
mask_size: 256
batch_size: 16
eval_batch_size: null
num_workers: 2
pin_memory: false
val_fraction: 0.1
val_seed: 0
shuffle_seed: ${seed}   # train order = f(seed, epoch): exact mid-epoch resume
pairs: null             # null | illumination | view | mixed
train_ratio: 0.6
split_seed: 42
verify: full            # none | header | full (decode every image the split reads, at setup)
require_masks: false    # true: an NG view without a mask file is an error (M2AD's rule: normal image)
on_error: raise         # raise | skip
