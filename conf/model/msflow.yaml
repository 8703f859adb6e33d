# MSFlow (Zhou et al., TNNLS 2024): frozen CNN pyramid, parallel flows [2, 5, 8] with positional
# conditioning, fusion flow, NLL loss; "add" map and top-3 % score of the "mul" map. EfficientNet-Lite0
# by default; the official WideResNet50-2 from a local file with
# `backbone@model.backbone=wide_resnet50_2_file` (see baselines/msflow/README.md).
defaults:
  - /backbone@backbone: efficientnet_lite0
  - /loss@losses.nll: msflow_nll
  - _self_

_target_: baselines.msflow.model.MSFlow
parallel_blocks: [2, 5, 8]
condition_channels: 64     # positional-encoding channels (c_conds)
clamp: 1.9                 # AllInOne affine clamping and the fusion coupling's soft clamp
pool: avg                  # avg (official: AvgPool 3/2/1) | max | none
score_fraction: 0.03       # image score: mean of the top 3 % of the "mul" map
anomaly_map_mode: add      # add (official localisation map) | mul
precision: fp32            # the flows' precision (fp32 | bf16); the backbone keeps its own
input_size: null           # null: the datamodule's image_size; e.g. 256 to run at the M2AD CNN size
blur_sigma: 4.0            # M2AD's map smoothing, as every method (the official code has none)
standardize: true          # per-channel standardisation of the pooled features, fitted on training images
standardize_batches: 32    # training batches it is fitted on (null: the whole split)
