# @package scheduler
# Warm-up / stable / decay (pico_lab.models.schedules.warmup_stable_decay): replaces the protocol's schedule,
# e.g. `+schedule=wsd`. Before its decay the lr at a step does not depend on where the run stops.
_target_: pico_lab.models.schedules.warmup_stable_decay
_partial_: true
total_steps: null        # the run's schedule length (module.schedule_steps, default the step budget)
stop_step: null          # where this run stops (the step budget)
warmup_fraction: 0.01    # Dinomaly's 100 of 10,000
decay_fraction: 0.1      # the last 10 % of the run decays linearly to final_ratio x lr
final_ratio: 0.1
