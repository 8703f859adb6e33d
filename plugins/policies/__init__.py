"""Active re-orientation policies (``policy`` plugins: the paper's (§3.6) and baselines)."""
