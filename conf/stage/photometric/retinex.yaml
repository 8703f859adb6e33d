_target_: plugins.stages.retinex.RetinexStage
grid: 28              # illumination field resolution (28 x 28 at any input size; 8 px cells at 224)
width: 32
eps: 1.0e-3
frozen: true          # pre-train once, then freeze (the encoder feature cache applies)
pretrain_steps: 100
pretrain_lr: 3.0e-3
pretrain_size: 128     # fit the (smooth, fixed-grid) illumination field at 128 px: cheaper per step
loss:
  _target_: plugins.losses.retinex.RetinexLoss
  reconstruction: 1.0
  smoothness: 0.1
  agreement: 1.0
