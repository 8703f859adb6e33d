"""PatchCore (Roth et al., CVPR 2022): a memory bank of locally aware patch features, no training."""
