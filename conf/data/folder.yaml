# MVTec-AD-style folders: <root>/<category>/{train/good, test/<defect>, ground_truth/<defect>}.
_target_: pico_lab.data.folder.FolderDataModule
root: ${paths.data_dir}/mvtec   # <root>/<category>/train/good/*.png (checked at setup)
categories: null
image_size: 256
mask_size: 256
batch_size: 16
eval_batch_size: null
num_workers: 2
pin_memory: false
val_fraction: 0.1
val_seed: 0
shuffle_seed: ${seed}   # train order = f(seed, epoch): exact mid-epoch resume
verify: full            # none | header | full (decode every image at setup)
on_error: raise
