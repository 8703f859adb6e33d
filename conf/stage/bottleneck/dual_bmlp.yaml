_target_: plugins.stages.dual_bmlp.DualPathBottleneck
dim: 384
expansion: 4
compression: 4
dropout: 0.2
drop_path: 0.1
