# PatchCore (Roth et al., CVPR 2022): frozen ViT patch features (blocks 5-6 and 7-8 averaged, 3x3 local
# average, channel-pooled to 384), one greedy-coreset memory bank per class (10 % of the training patches,
# selected on a 128-d sparse random projection), nearest-neighbour scoring with the paper's re-weighting.
# No training: task=train fits the banks in one pass and tests. See baselines/patchcore/README.md.
#   python -m pico_lab model=patchcore
#   python -m pico_lab model=patchcore backbone@model.backbone=efficientnet_lite0 'model.backbone.layers=[2,3]' \
#       'model.feature_groups=[[0],[1]]' model.embed_dim=null data.image_size=256 model.input_size=256
defaults:
  - /backbone@backbone: dinov2_vits14_imgfocus
  - _self_

_target_: baselines.patchcore.model.PatchCore
backbone:
  layers: [5, 6, 7, 8]
feature_groups: [[0, 1], [2, 3]]   # levels: mean of blocks 5-6, mean of blocks 7-8 (indices into backbone.layers)
pool_size: 3               # local neighbourhood average (stride 1)
embed_dim: 384             # channel average pooling of the concatenated levels (null: keep all channels)
coreset_ratio: 0.1         # anomalib's coreset_sampling_ratio default
max_candidates: null       # optional random pre-subsample of each bank's patches before the coreset
projection_dim: 128        # sparse random projection for the coreset selection (the paper's 128)
num_neighbors: 9           # re-weighting neighbourhood of the image score (anomalib default)
unified: false             # false: one bank per class (training images of that class only); true: one bank
blur_sigma: 4.0            # map smoothing, as the other methods
chunk_size: 4096           # query patches per nearest-neighbour chunk (memory: chunk x bank distances)
input_size: 224
seed: ${seed}
