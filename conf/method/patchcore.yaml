# @package _global_
# PatchCore (training-free: per-class memory banks fitted once on the training split).
defaults:
  - override /model: patchcore
  - _self_
