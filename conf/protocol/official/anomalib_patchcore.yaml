# @package _global_
# anomalib's PatchCore has no optimiser or schedule (training-free): the same under every protocol.
protocol_name: official
optimizer:
  _target_: torch.optim.Adam
  _partial_: true
scheduler: null
module:
  gradient_clip_norm: null
