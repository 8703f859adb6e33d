# A uniformly random unvisited candidate pose, seeded by (seed, case).
_target_: plugins.policies.random_views.RandomPolicy
protocol: evidence       # stop on positive evidence or a covered surface; decide by the maximum score
uncertainty: map
