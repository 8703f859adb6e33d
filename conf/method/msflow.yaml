# @package _global_
# MSFlow (normalising flows on a frozen CNN; its feature standardisation is fitted on the training split).
defaults:
  - override /model: msflow
  - _self_
