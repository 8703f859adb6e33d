_target_: baselines.dinomaly.stages.LinearAttentionDecoder
dim: 384
depth: 8
heads: 6
mlp_ratio: 4.0
qkv_bias: true
