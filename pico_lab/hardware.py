"""What this machine's CPU does fast: bf16 is native only with AMX or AVX-512-BF16.

On an AVX2-only CPU PyTorch runs a bf16 matrix product through a slow fallback: a (3136 x 384) x (384 x 1536)
``linear`` took 1.83 s in bf16 against 0.23 s in fp32 on a 2-core AVX2 AMD EPYC host (8x), so a run of the
default config (bf16 backbone, ``bf16-mixed`` trainer) is many times slower there than in fp32 — 2-3 min per
training step of ablation (e) instead of a few seconds. :func:`warn_if_bf16_is_emulated` says so at start-up,
naming the keys to change; nothing is changed for the user, since fp32 gives different rounding from the bf16
reference runs.
"""

from __future__ import annotations

import logging

import torch
from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)


def cpu_has_native_bf16() -> bool:
    """True when the CPU has AMX tiles or AVX-512-BF16, the instructions PyTorch's bf16 kernels use."""
    return bool(torch.cpu._is_amx_tile_supported() or torch.cpu._is_avx512_bf16_supported())


def runs_on_cpu(cfg: DictConfig) -> bool:
    accelerator = str(OmegaConf.select(cfg, "trainer.accelerator", default="auto"))
    return accelerator == "cpu" or (accelerator == "auto" and not torch.cuda.is_available())


def bf16_keys(cfg: DictConfig) -> list[str]:
    """The dotted keys of ``cfg`` whose value asks for bf16 (``precision: bf16``, ``bf16-mixed``, ...)."""
    found: list[str] = []

    def walk(node, prefix: str) -> None:
        if isinstance(node, dict):
            for key, value in node.items():
                walk(value, f"{prefix}.{key}" if prefix else str(key))
        elif isinstance(node, list):
            for index, value in enumerate(node):
                walk(value, f"{prefix}.{index}")
        elif isinstance(node, str) and node.startswith("bf16") and prefix.rsplit(".", 1)[-1] == "precision":
            found.append(prefix)

    walk(OmegaConf.to_container(cfg, resolve=False), "")
    return found


def warn_if_bf16_is_emulated(cfg: DictConfig) -> bool:
    """Log one warning when a CPU run asks for bf16 on a CPU without native bf16; True when it warned."""
    keys = bf16_keys(cfg)
    if not keys or not runs_on_cpu(cfg) or cpu_has_native_bf16():
        return False
    fixes = " ".join(f"{key}={'32' if key == 'trainer.precision' else 'fp32'}" for key in keys)
    log.warning(
        "this CPU (%s) has neither AMX nor AVX-512-BF16, so bf16 runs emulated, several times slower than fp32 "
        "(8x for a ViT-S linear layer on an AVX2 host); %s ask for bf16. For speed add: %s "
        "(the numbers then differ in rounding from the bf16 reference runs)",
        torch.backends.cpu.get_cpu_capability(),
        ", ".join(keys),
        fixes,
    )
    return True
