# Recorded views of an M2AD-layout data set as the discrete pose set (the test split only).
_target_: plugins.envs.replay.ReplayEnv
root: null             # null: the data set the checkpoint was trained on; or /path/to/M2AD_256
categories: null       # null: every class of the test split
illuminations: null    # null: every illumination (one drawn per case); e.g. [I04, I07]
criteria: {}           # overrides of pico_lab.active.hard_cases.HardCaseCriteria
background: null       # an image of the empty cell (same camera) for the object's silhouette; null: every pixel
foreground_threshold: 25.0  # channel difference to the background that counts as object
