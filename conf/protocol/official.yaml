# @package _global_
# Each method's published schedule: the file protocol/official/<model>.yaml of the chosen model.
defaults:
  - official@_global_: ${model}
  - _self_

protocol_name: official
