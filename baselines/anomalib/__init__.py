"""anomalib 2.7's Dinomaly and PatchCore as ``model`` plugins, for side-by-side runs against ours.

They wrap anomalib's torch models on our weights (optional extra ``bench``: ``pip install -e '.[bench]'``);
without anomalib they are registered but cannot be built. Runs recorded before these modules moved here name
``pico_lab.bench.anomalib_*``; :data:`pico_lab.safe_config.MOVED_TARGETS` maps those names to these.
"""
