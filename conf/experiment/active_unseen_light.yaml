# @package _global_
# The unseen-light study, a labelled side study and never the headline of +experiment=active: the loop's detector
# is a job of the light-shift sweep (+experiment=light_shift: trained and calibrated on I01 soft fill + I10
# coloured mix only), the cases are the headline's (the same sim-arm hard cases under I04 / I07, lights that
# detector never saw), and every threshold, tau and score reference comes from normal calibration objects under
# the training lights I01 / I10, so nothing of the held-out lights reaches a decision rule.
#   python -m pico_lab +experiment=active_unseen_light                          # PiCo (d) of seed 0
#   python -m pico_lab +experiment=active_unseen_light unseen_light.method=patchcore
# The light-shift checkpoints are not committed: the sweep's job of that method and seed must be on disk
# (outputs/reference/light_shift/, kept there for this study).
defaults:
  - active
  - _self_

experiment_name: active_unseen_light
unseen_light:
  method: pico_full        # a +method of the light-shift sweep: pico_full | pico_no_stage1 | patchcore | dinomaly | msflow
  sweep: ${paths.outputs_dir}/reference/light_shift
ckpt: ${unseen_light.sweep}/+experiment=light_shift,+method=${unseen_light.method},seed=${seed}/checkpoints/last.ckpt
active:
  calibration:
    rigs: [I01, I10]       # the detector's training lights (thresholds, tau and the score reference)
  detectors_from: []       # the comparison's jobs saw I04 / I07 in training: no passive rows from them
  passive_defaults: []     # add light-shift jobs by hand: '+active.passive_models.dinomaly="outputs/…/checkpoints/last.ckpt"'
