# RD++ multi-projection loss: weight * (ssot * SSOT + reconstruction * recon + contrast * contrast) / normaliser
# (official main.py weight_proj 0.2; utils_train.py Revisit_RDLoss 1 / 0.01 / 0.1 / 1.11).
_target_: baselines.rdpp.losses.ProjectionLoss
weight: 0.2
ssot: 1.0
reconstruction: 0.01
contrast: 0.1
normaliser: 1.11
margin: 0.5            # CosineEmbeddingLoss margin of the contrast term
blur: 0.05             # geomloss Sinkhorn: blur, epsilon-scaling factor and diameter as the official code
scaling: 0.95
diameter: 1.0e7
