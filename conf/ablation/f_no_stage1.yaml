# @package _global_
# (f) = (d) without Stage I (identity photometric stage).
defaults:
  - override /stage/photometric@model.photometric: identity
  - _self_

ablation_variant: f_no_stage1
