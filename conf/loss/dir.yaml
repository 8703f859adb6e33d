_target_: plugins.losses.dir.DisentangledInvarianceRegulariser
weight: 0.1           # alpha (paper Table 2: 0.1 best, 0.2 over-smooths)
illumination_term: true
pose_term: true
