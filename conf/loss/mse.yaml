_target_: pico_lab.models.toy.ReconstructionMSE
weight: 1.0
