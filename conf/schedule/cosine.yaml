# @package scheduler
# The uniform protocol's schedule (paper §4.1): cosine decay to final_ratio x lr over the run, e.g. `+schedule=cosine`.
_target_: pico_lab.models.schedules.warm_cosine
_partial_: true
total_steps: null
warmup_fraction: 0.0
final_ratio: 0.1
