# @package _global_
# Table 2 (a), baseline: Stage I + dual-path bMLP; Dinomaly's linear-attention decoder; no DIR.
defaults:
  - override /stage/decoder@model.decoder: linear_attention
  - _self_

ablation_variant: a_bmlp
model:
  losses:
    dir: null
