"""Loss plugins (``WeightedLoss`` subclasses) composed into a model's ``losses`` dict."""
