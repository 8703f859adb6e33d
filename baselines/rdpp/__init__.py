"""RD++ (Tien et al., CVPR 2023) as a model plugin: see README.md in this folder."""
