# @package _global_
# Dinomaly, the reconstruction baseline PiCo builds on.
defaults:
  - override /model: dinomaly
  - _self_
