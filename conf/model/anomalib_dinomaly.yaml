# anomalib 2.7's Dinomaly (needs the `bench` extra: pip install -e ".[bench]") on our ViT-S/14 weights, trained
# and tested by our LightningModule and evaluator: the side-by-side reference for model=dinomaly
# (baselines/anomalib/dinomaly.py; +experiment=dinomaly_vs_anomalib). Its own optimiser and schedule are
# conf/protocol/official/anomalib_dinomaly.yaml (anomalib has no other): use it with protocol=official.
_target_: baselines.anomalib.dinomaly.AnomalibDinomaly
input_size: 224
cache_dir: ${paths.cache_dir}
seed: ${seed}
