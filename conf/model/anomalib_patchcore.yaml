# anomalib 2.7's PatchCore (needs the `bench` extra: pip install -e ".[bench]") on our EfficientNet-Lite0
# weights, stride 8 + 16, one model per class: the side-by-side reference for model=patchcore
# (baselines/anomalib/patchcore.py; outputs/reference/patchcore_vs_anomalib/).
_target_: baselines.anomalib.patchcore.AnomalibPatchCore
categories: ${data.categories}
coreset_ratio: 0.1
num_neighbors: 9
input_size: 224
seed: ${seed}
