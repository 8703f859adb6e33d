"""Test-time evaluation: the evaluator callback, the predictions file format, per-class tables."""
