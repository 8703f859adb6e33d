"""Suite ``memory``: peak RSS of a short run of the default config, in a child process."""

from __future__ import annotations

import resource
import subprocess
import sys
import time

from omegaconf import DictConfig

from pico_lab.registry import register


@register("bench", "memory")
def training_memory(cfg: DictConfig) -> list[dict]:
    """Peak RSS of a short training + test run of the default config (a child process): ``bench.memory_steps``
    training steps, ``bench.memory_test_batches`` test batches. A short run's peak is a lower bound of the main
    job's (glibc's heap grows over its first ~150 steps: ``outputs/reference/first_run_avx2/rss_mib.txt``), whose
    own peak is measured with ``/usr/bin/time -v`` in its run folder. Validation takes as many batches as the
    test; no phase estimate."""
    steps = int(cfg.bench.memory_steps)
    test_batches = int(cfg.bench.memory_test_batches)
    command = [
        sys.executable,
        "-m",
        "pico_lab",
        f"trainer.max_steps={steps}",
        f"trainer.limit_val_batches={test_batches}",
        f"trainer.limit_test_batches={test_batches}",
        "estimate=false",  # the phase estimate's timed copy of the model: minutes, and freed before training
        "logger=none",
        f"paths.root_dir={cfg.paths.output_dir}/memory_run",
        f"paths.cache_dir={cfg.paths.cache_dir}",
        f"paths.data_dir={cfg.paths.data_dir}",
    ]
    start = time.perf_counter()
    result = subprocess.run(command, capture_output=True, text=True)
    if result.returncode != 0:
        raise RuntimeError(f"memory run failed: {result.stderr[-2000:]}")
    peak_gib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 2**20  # KiB on Linux
    return [
        {
            "suite": "memory",
            "name": f"peak RSS, default config, {steps} training steps + {test_batches} validation and test batches",
            "value": round(peak_gib, 2),
            "unit": "GiB (target ≤ 2.5)",
            "seconds": round(time.perf_counter() - start),
        }
    ]
