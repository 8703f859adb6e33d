# Next-best-view baseline: the pose farthest from every pose seen so far (viewpoint diversity).
_target_: plugins.policies.coverage.CoveragePolicy
protocol: evidence       # stop on positive evidence or a covered surface; decide by the maximum score
uncertainty: map
