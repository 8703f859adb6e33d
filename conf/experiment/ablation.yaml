# @package _global_
# Paper Table 2 as one command: every `ablation` variant x 3 seeds at one fixed per-run budget,
# then ablation.{md,csv,tex} (per class and defect type, mean and 95 % t-interval over seeds, per-seed class
# means), ablation_long.csv and ablation_claims.{md,csv,tex} (Table 2's claims, paired by seed) in the sweep dir.
#   python -m pico_lab +experiment=ablation
defaults:
  - override /data: pico_sim
  - override /protocol: uniform   # the paper's protocol (the main job's own is protocol=main)
  - override /model: pico
  - _self_

experiment_name: ablation
trainer:
  max_epochs: -1
  max_steps: 800          # the reference budget (README "Amendment (2026-12-15)")

hydra:
  mode: MULTIRUN
  sweeper:
    params:
      seed: 0,1,2             # outermost: a stopped sweep leaves whole seeds
      +ablation: a_bmlp,b_dir01,c_dir02,d_full,e_cib,f_no_stage1
  callbacks:
    table:
      _target_: pico_lab.reports.comparison_table.ComparisonTable
      name: ablation
      metrics: [O-AUROC, I-AUROC, AUPRO]
      method_group: ablation     # the job's +ablation choice
      method_order: [a_bmlp, b_dir01, c_dir02, d_full, e_cib, f_no_stage1]
      labels:
        a_bmlp: (a) Stage I + bMLP
        b_dir01: (b) + DIR α=0.1
        c_dir02: (c) + DIR α=0.2
        d_full: (d) + DIR α=0.1 + LA3 (full)
        e_cib: (e) = (d) + CIB
        f_no_stage1: (f) = (d) − Stage I
      reference: a_bmlp
      target: d_full
      interval: t95
      digits: 1
      caption: "PiCo ablation (paper Table 2): O-AUROC/I-AUROC/AUPRO in %, mean over seeds"
      claims:   # ablation_claims.{md,csv,tex}
        - {target: d_full, reference: a_bmlp, metric: O-AUROC, source: "Table 2: (d) above (a)"}
        - {target: d_full, reference: b_dir01, metric: O-AUROC, source: "Table 2: (d) above (b)"}
        - {target: d_full, reference: c_dir02, metric: O-AUROC, source: "Table 2: (d) above (c)"}
        - {target: b_dir01, reference: c_dir02, metric: O-AUROC, source: "Table 2 / §4.3: α=0.1 above α=0.2"}
