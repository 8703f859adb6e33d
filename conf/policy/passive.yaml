# Never moves: decides at the starting view (every static method's setting).
_target_: plugins.policies.passive.PassivePolicy
protocol: evidence       # stop on positive evidence or a covered surface; decide by the maximum score
uncertainty: map
