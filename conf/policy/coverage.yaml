# Next-best-view baseline: the pose farthest from every pose seen so far (viewpoint diversity).
_target_: plugins.policies.coverage.CoveragePolicy
