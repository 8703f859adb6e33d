# The trainer's precision when the run's precision is bf16 (Lightning's bf16 autocast).
precision: bf16-mixed
