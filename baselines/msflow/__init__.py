"""MSFlow (Zhou et al., TNNLS 2024) as a model plugin: see README.md in this folder."""
