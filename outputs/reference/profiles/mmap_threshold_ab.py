"""Peak RSS and seconds per step of the main job's PiCo training step (fp32, AdamW, cached features after the
first step) with glibc's dynamic mmap threshold and with it pinned at 1 MiB (``MALLOC_MMAP_THRESHOLD_``, what
``pico_lab.memory.pin_mmap_threshold`` sets; this script does not go through the entry point, so without the
variable glibc's threshold stays dynamic). Run from the checkout, nothing else running:

    for r in 1 2; do python outputs/reference/profiles/mmap_threshold_ab.py 8 dynamic
        MALLOC_MMAP_THRESHOLD_=1048576 python outputs/reference/profiles/mmap_threshold_ab.py 8 pinned; done

Per step it also prints the kernel time and minor page faults (what the pin costs), and at the end the process's
transparent huge pages (``GLIBC_TUNABLES=glibc.malloc.hugetlb=1`` variants in the .txt).
"""

import resource
import sys
import time

import torch
from omegaconf import open_dict

from pico_lab.configs import compose_config
from pico_lab.tasks.common import build_module

torch.manual_seed(0)
cfg = compose_config(["paths.output_dir=/tmp/mmap_threshold_ab"])
with open_dict(cfg):
    cfg.pop("hydra", None)
model = build_module(cfg).model
model.train()
optimizer = torch.optim.AdamW([p for p in model.parameters() if p.requires_grad], lr=1e-4)
n = cfg.data.batch_size
batch = {"image": torch.rand(n, 3, 256, 256), "path": [f"p{i}" for i in range(n)], "category": ["c"] * n,
         "object": [str(i // 2) for i in range(n)], "view": ["v"] * n, "illumination": ["I01", "I10"] * (n // 2)}
seconds, system, faults = [], [], []
for _ in range(int(sys.argv[1])):
    before = resource.getrusage(resource.RUSAGE_SELF)
    start = time.perf_counter()
    outputs = model(batch)
    total = sum(loss.weight * loss(outputs, batch, 0) for loss in model.losses.values())
    optimizer.zero_grad(set_to_none=True)
    total.backward()
    optimizer.step()
    seconds.append(time.perf_counter() - start)
    after = resource.getrusage(resource.RUSAGE_SELF)
    system.append(after.ru_stime - before.ru_stime)  # kernel time: page faults of fresh mappings, less noisy
    faults.append(after.ru_minflt - before.ru_minflt)
peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
huge = next((line.split()[1] for line in open("/proc/self/smaps_rollup") if line.startswith("AnonHugePages")), "?")
print(sys.argv[2], "s/step", [round(s, 2) for s in seconds], "peak RSS MiB", round(peak), "AnonHugePages kB", huge)
print(sys.argv[2], "system s/step", [round(s, 2) for s in system], "minor faults/step", faults)
