"""Canonicalization stages (paper §3.2–3.4): photometric (I), bottleneck (II), decoder (III)."""
