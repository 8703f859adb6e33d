# RD++ reverse-distillation loss: sum over levels of mean_b [1 - cos(flatten(T), flatten(S))].
_target_: baselines.rdpp.losses.ReverseDistillationCosine
weight: 1.0
