_target_: plugins.losses.global_cosine_hm.GlobalCosineHardMining
weight: 1.0
p_final: 0.9
ramp_fraction: 0.1      # p ramps to p_final over this fraction of the run (officially 1,000 of 10,000 iterations)
easy_factor: 0.1
