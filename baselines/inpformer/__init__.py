"""INP-Former (Luo et al., CVPR 2025) as a model plugin: see README.md in this folder."""
