# @package _global_
# Table 2 (c): (a) + DIR with alpha = 0.2.
defaults:
  - override /stage/decoder@model.decoder: linear_attention
  - _self_

ablation_variant: c_dir02
model:
  losses:
    dir:
      weight: 0.2
