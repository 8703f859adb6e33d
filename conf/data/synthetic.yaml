_target_: pico_lab.data.synthetic.SyntheticDataModule
image_size: 32
categories: [stripes, waves]
train_objects: 4
val_objects: 2
test_objects: 4
views: 4
illuminations: 2
batch_size: 8
num_workers: 0
seed: ${seed}
