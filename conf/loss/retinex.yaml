_target_: plugins.losses.retinex.RetinexLoss
weight: 1.0
reconstruction: 1.0
smoothness: 0.1
agreement: 1.0
