# @package _global_
# Table 2 (d), the paper's full model: Stage I + dual-path bMLP + DIR (alpha 0.1) + LA3 (= model=pico).
ablation_variant: d_full
model:
  losses:
    dir:
      weight: 0.1
