_target_: plugins.losses.cib.ConditionalInformationBottleneck
weight: 0.1           # beta
dim: 384
hidden: 256
num_views: 12
view_step: 30
num_illuminations: 10
reversal_scale: 1.0
