_target_: pico_lab.models.stages.IdentityStage
