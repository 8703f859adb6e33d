# Dinomaly (Guo et al. 2025) as the same pipeline: no Stage I, noisy bMLP, linear attention,
# global cosine loss with hard mining. ViT-S/14 by default; ViT-B/14-reg from a local file via
# backbone=timm_file (see baselines/dinomaly/README.md).
defaults:
  - /backbone@backbone: dinov2_vits14_imgfocus
  - /stage/photometric@photometric: identity
  - /stage/bottleneck@bottleneck: noisy_bmlp
  - /stage/decoder@decoder: linear_attention
  - /loss@losses.cosine: global_cosine_hm
  - _self_

_target_: pico_lab.models.pipeline.CanonicalizationPipeline
encoder_groups: [[0, 1, 2, 3], [4, 5, 6, 7]]
decoder_groups: [[0, 1, 2, 3], [4, 5, 6, 7]]
score_fraction: 0.01
blur_sigma: 4.0
feature_cache: true
cache_storage: file           # training features in a run-local, unlinked file (page cache, not RSS); memory | file | disk
input_size: 224         # encoder input (16 x 16 patches of 14); data of another size is resized
