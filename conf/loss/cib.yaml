_target_: plugins.losses.cib.ConditionalInformationBottleneck
weight: 0.1           # beta
dim: 384
hidden: 256
num_views: 12
view_step: 30
num_illuminations: 10
confusion_weight: 1.0   # the model's term, KL(uniform || classifier), against the classifier's cross-entropy
