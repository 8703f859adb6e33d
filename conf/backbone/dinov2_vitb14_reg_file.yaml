# Dinomaly's published encoder: official DINOv2 ViT-B/14 with 4 registers (Apache-2.0), from a
# local copy of dinov2_vitb14_reg4_pretrain.pth (download it where you have network), e.g.
#   backbone@model.backbone=dinov2_vitb14_reg_file model.backbone.path=path/to/dinov2_vitb14_reg4_pretrain.pth
# Position embeddings are interpolated as Dinomaly's encoder loader does (offset 0.1, no antialias).
# precision (fp32 | bf16): the run's `precision=` choice (auto: what this hardware runs natively); an explicit
# model.backbone.precision=fp32 wins. bf16: autocast inside forward, outputs float32.
defaults:
  - /precision/backbone@_here_: ${pico_lab_precision:${oc.select:precision,auto},${oc.select:trainer,cpu}}
  - _self_

_target_: pico_lab.backbones.timm_file.TimmFile
arch: vit_base_patch14_reg4_dinov2
path: ???                    # your local copy of dinov2_vitb14_reg4_pretrain.pth
layers: [2, 3, 4, 5, 6, 7, 8, 9]
sha256: null                 # fill in the sha256 of your copy to pin it
state_dict_key: null
strip_prefix: ""
timm_filter: true
model_kwargs: {}
mean: null
std: null
pos_interpolation_offset: 0.1  # Dinomaly: offset 0.1, no antialias (official hub reg models: 0.0 + antialias)
pos_interpolation_antialias: false
channels_last: true           # CNNs only: NHWC convolutions (faster on CPU)
name: dinov2_vitb14_reg4
