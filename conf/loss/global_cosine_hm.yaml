_target_: plugins.losses.global_cosine_hm.GlobalCosineHardMining
weight: 1.0
p_final: 0.9
ramp_iters: 1000
easy_factor: 0.1
