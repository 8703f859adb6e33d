_target_: plugins.stages.softmax_attention.SoftmaxAttentionDecoder
dim: 384
depth: 8
heads: 6
mlp_ratio: 4.0
qkv_bias: true
