_target_: baselines.dinomaly.stages.NoisyBottleneckMLP
dim: 384
expansion: 4
dropout: 0.2
