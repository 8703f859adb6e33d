# Any timm architecture with weights from a local file (strict load, optional sha256).
# Set arch, path and layers, e.g. for a model whose defaults pick /backbone@backbone:
#   backbone@model.backbone=timm_file model.backbone.arch=vit_small_patch14_dinov2 \
#     model.backbone.path=path/to/dinov2_vits14_pretrain.pth model.backbone.layers=[2,3,4,5,6,7,8,9]
# ViTs (timm VisionTransformer) return patch tokens of blocks `layers`; other architectures
# return feature maps of their feature_info levels `layers`.
# precision (fp32 | bf16): the run's `precision=` choice (auto: what this hardware runs natively); an explicit
# model.backbone.precision=fp32 wins. bf16: autocast inside forward, outputs float32.
defaults:
  - /precision/backbone@_here_: ${pico_lab_precision:${oc.select:precision,auto},${oc.select:trainer,cpu}}
  - _self_

_target_: pico_lab.backbones.timm_file.TimmFile
arch: ???
path: ???
layers: ???
sha256: null                 # hex sha256 of the file; null skips the check
state_dict_key: null         # e.g. "model" or "state_dict" when the file nests the weights
strip_prefix: ""             # e.g. "module." for DDP checkpoints
timm_filter: true            # apply timm's checkpoint_filter_fn (official DINOv2 -> timm names)
model_kwargs: {}             # extra timm.create_model arguments
mean: null                   # null: the architecture's timm pretrained_cfg
std: null
pos_interpolation_offset: 0.0
pos_interpolation_antialias: false
channels_last: true           # CNNs only: NHWC convolutions (faster on CPU)
name: null
