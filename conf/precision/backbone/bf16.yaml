# A backbone's precision when the run's precision is bf16: autocast inside its forward, outputs float32.
precision: bf16
