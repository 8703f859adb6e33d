# @package _global_
# (e) = (d) + the CIB loss (adversarial bound on I(z; view, illumination), beta 0.1).
defaults:
  - /loss@model.losses.cib: cib
  - _self_

ablation_variant: e_cib
