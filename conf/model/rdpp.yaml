# RD++ (Tien et al., CVPR 2023): frozen CNN teacher, multi-projection, OCBE, reverse-distillation
# student; SSOT + reconstruction + contrast losses on synthetic anomalies. EfficientNet-Lite0 by
# default (real ImageNet weights from the package registry); the official WideResNet50-2 from a local
# file with `backbone@model.backbone=wide_resnet50_2_file` (see baselines/rdpp/README.md).
defaults:
  - /backbone@backbone: efficientnet_lite0
  - /loss@losses.cosine: rdpp_cosine
  - /loss@losses.projection: rdpp_projection
  - _self_

_target_: baselines.rdpp.model.RDPP
synthesizer:            # keyword arguments of baselines.rdpp.anomalies.AnomalySynthesizer
  kind: simplex          # simplex (RD++ official) | draem (M2AD's wrapper: Perlin mask + textures)
  amplitude: 0.2         # simplex: noise amplitude added to the [0, 1] image
  min_size: 0.0390625    # simplex: patch side in [min_size, max_size) x image side (10/256 .. 1/8)
  max_size: 0.125
  octaves: 6
  persistence: 0.6
  frequency: 32.0
  textures: [brick, grass, gravel, immunohistochemistry, hubble_deep_field, coffee, procedural]
  perlin_max_exponent: 6 # draem: Perlin lattice 2^[0, 6) per axis
  threshold: 0.5
  max_beta: 0.8
  anomaly_probability: 0.5
  seed: null             # null: drawn from the run seed
ocbe_depth: 3
ocbe_width: null         # null: c3 (1024 for WideResNet50-2)
embed_dim: null          # null: 2 * c3 (2048 for WideResNet50-2)
decoder_depths: [3, 4, 6]
decoder_width_ratio: 0.5
decoder_output_relu: null  # null: ReLU outputs iff the teacher's features are non-negative
map_reduction: add       # add (official) | mean | mul
blur_sigma: 4.0
score_fraction: 0.0      # 0: max of the map (official RD++); 0.01: mean of the top 1 % (M2AD's wrapper)
input_size: null         # null: the datamodule's image_size; e.g. 256 to run at the official size
