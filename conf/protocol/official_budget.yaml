# @package _global_
# protocol=official (each method's published optimiser and schedule) plus each method's published training budget,
# official_budget.{max_steps,max_epochs} from official_budget/<model>.yaml (a model without one: a single pass).
# The node is an input: the primary config's trainer budget comes later, so an experiment that wants it maps it into
# trainer.max_steps / trainer.max_epochs (conf/experiment/baselines_official_gpu.yaml).
defaults:
  - official
  - _self_
  - optional official_budget@_global_: ${model}

protocol_name: official_budget
official_budget:
  max_epochs: 1
  max_steps: -1
