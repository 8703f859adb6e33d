# A uniformly random unvisited candidate pose, seeded by (seed, case).
_target_: plugins.policies.random_views.RandomPolicy
