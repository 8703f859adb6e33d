# The paper's policy: argmin_p E[U(p)], E from the validation prior of U per (view, light),
# corrected by the residuals of the views already seen (Gaussian kernel over the pose distance).
_target_: plugins.policies.uncertainty_greedy.UncertaintyGreedyPolicy
length_scale_deg: 45.0
prior_strength: 1.0
protocol: paper          # Algorithm 1: stop once U < tau, decide at that view
uncertainty: eq7         # the paper's Eq. 7 (squared reconstruction error, in feature space); map: scale-free
