"""Active re-orientation policies (``policy`` plugins; paper §3.6, issue #8 item 3)."""
