"""Dinomaly (Guo et al., CVPR 2025) as plugins of the shared canonicalization pipeline."""
