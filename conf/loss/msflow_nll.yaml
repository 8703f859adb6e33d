# MSFlow's negative log-likelihood: mean_b [sum_l 1/2 |z_l|^2 - log|det J|].
_target_: baselines.msflow.losses.FlowNLL
weight: 1.0
per_dimension: false   # true: divide by the number of latent dimensions (the official loss is not divided)
