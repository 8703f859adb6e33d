defaults:
  - /stage/photometric@photometric: identity
  - /loss@losses.recon: mse
  - _self_

_target_: pico_lab.models.toy.ToyAutoencoder
width: 8
score_fraction: 0.01
