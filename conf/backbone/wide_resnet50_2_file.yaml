# RD++ / MSFlow's published teacher: WideResNet50-2 (torchvision ImageNet weights, BSD-3-Clause),
# from a local copy of torchvision's wide_resnet50_2-95faca4d.pth (same key names as timm's
# wide_resnet50_2), e.g. backbone@model.backbone=wide_resnet50_2_file model.backbone.path=PATH.
# layers 1..3 = layer1..layer3: 256@64², 512@32², 1024@16² at 256 px.
# precision (fp32 | bf16): the run's `precision=` choice (auto: what this hardware runs natively); an explicit
# model.backbone.precision=fp32 wins. bf16: autocast inside forward, outputs float32.
defaults:
  - /precision/backbone@_here_: ${pico_lab_precision:${oc.select:precision,auto},${oc.select:trainer,cpu}}
  - _self_

_target_: pico_lab.backbones.timm_file.TimmFile
arch: wide_resnet50_2
path: ???                    # your local copy of wide_resnet50_2-95faca4d.pth
layers: [1, 2, 3]
sha256: null                 # fill in the sha256 of your copy to pin it
state_dict_key: null
strip_prefix: ""
timm_filter: true
model_kwargs: {}
mean: null
std: null
pos_interpolation_offset: 0.0
pos_interpolation_antialias: false
channels_last: true           # CNNs only: NHWC convolutions (faster on CPU)
name: wide_resnet50_2
