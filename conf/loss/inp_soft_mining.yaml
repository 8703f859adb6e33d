# INP-Former's soft-mining global cosine loss (global_cosine_hm_adaptive): gradients x (d / mean d)^exponent.
_target_: baselines.inpformer.losses.SoftMiningCosine
weight: 1.0
exponent: 3.0
