# PiCo (paper §3): Retinex Stage I, dual-path bMLP, LA3 decoder; global cosine + DIR losses.
defaults:
  - /backbone@backbone: dinov2_vits14_imgfocus
  - /stage/photometric@photometric: retinex
  - /stage/bottleneck@bottleneck: dual_bmlp
  - /stage/decoder@decoder: la3
  - /loss@losses.cosine: global_cosine_hm
  - /loss@losses.dir: dir
  - _self_

_target_: pico_lab.models.pipeline.CanonicalizationPipeline
encoder_groups: [[0, 1, 2, 3], [4, 5, 6, 7]]
decoder_groups: [[0, 1, 2, 3], [4, 5, 6, 7]]
score_fraction: 0.01
blur_sigma: 4.0
feature_cache: true
cache_storage: file           # training features in a run-local, unlinked file (page cache, not RSS); memory | file | disk
input_size: 224         # encoder input (16 x 16 patches of 14); data of another size is resized
