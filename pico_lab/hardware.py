"""Which precision a run uses: ``precision=auto`` (default) picks bf16 only where the hardware runs it natively.

On an AVX2-only CPU PyTorch runs a bf16 matrix product through a slow fallback: a (3136 x 384) x (384 x 1536)
``linear`` took 1.83 s in bf16 against 0.23 s in fp32 on a 2-core AVX2 AMD EPYC host (8x), so a bf16 run there is
many times slower than in fp32 — 2-3 min per training step of ablation (e) instead of a few seconds. Native bf16
means the CPU flags ``amx_bf16`` or ``avx512_bf16`` (AVX-512 alone is not enough: Cascade Lake emulates bf16), or a
CUDA GPU of compute capability >= 8.0 when the trainer is not ``trainer=cpu``.

The choice is made while Hydra composes the config (the resolver ``pico_lab_precision`` in the defaults lists of
``conf/config.yaml`` and ``conf/backbone/*.yaml`` selects ``conf/precision/{backbone,trainer}/{fp32,bf16}.yaml``),
so the composed config, ``.hydra/config.yaml``, the ``reuse`` comparison, the feature-cache key and checkpoints
hold the chosen value itself, never ``auto``; an explicit key (``model.backbone.precision=fp32``) still wins.
"""

from __future__ import annotations

import logging
import os
from functools import lru_cache
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

log = logging.getLogger(__name__)

#: The CPU flags (``/proc/cpuinfo``) of the instructions PyTorch's bf16 CPU kernels use.
NATIVE_BF16_FLAGS = ("amx_bf16", "avx512_bf16")
#: Space- or comma-separated CPU flags that replace ``/proc/cpuinfo``'s (tests; "what would this host choose").
CPU_FLAGS_ENV = "PICO_LAB_CPU_FLAGS"
#: The first CUDA compute capability with native bf16 tensor cores (Ampere).
BF16_CUDA_CAPABILITY = (8, 0)
PRECISIONS = ("auto", "fp32", "bf16")


@lru_cache(maxsize=1)
def _cpuinfo_flags() -> frozenset[str]:
    """The ``flags`` of ``/proc/cpuinfo``, read once (empty where there is no such file, e.g. macOS)."""
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return frozenset()
    for line in text.splitlines():
        if line.startswith("flags"):
            return frozenset(line.partition(":")[2].split())
    return frozenset()


def cpu_flags() -> frozenset[str]:
    faked = os.environ.get(CPU_FLAGS_ENV)
    return frozenset(faked.replace(",", " ").split()) if faked is not None else _cpuinfo_flags()


def cpu_has_native_bf16() -> bool:
    """True when the CPU has AMX-BF16 or AVX-512-BF16, the instructions PyTorch's bf16 kernels use."""
    return any(flag in cpu_flags() for flag in NATIVE_BF16_FLAGS)


@lru_cache(maxsize=1)
def cuda_capability() -> tuple[int, int] | None:
    """The compute capability of the first visible GPU, None without one (imports torch: GPU trainers only)."""
    import torch

    return tuple(torch.cuda.get_device_capability(0)) if torch.cuda.is_available() else None


def choose_precision(requested: str, trainer: str = "cpu") -> tuple[str, str]:
    """``(fp32 | bf16, why)`` for ``precision=requested`` under ``trainer=<trainer>`` (the config group choices)."""
    if requested not in PRECISIONS:
        raise ValueError(f"precision={requested!r}; expected one of {list(PRECISIONS)}")
    if requested != "auto":
        return requested, f"precision={requested} asked for"
    gpu = cuda_capability() if trainer != "cpu" else None  # trainer=cpu never touches torch.cuda
    if gpu is not None:
        shown = ".".join(map(str, gpu))
        if gpu >= BF16_CUDA_CAPABILITY:
            return "bf16", f"GPU of compute capability {shown} (>= 8.0: native bf16)"
        return "fp32", f"GPU of compute capability {shown} (< 8.0: no native bf16)"
    native = [flag for flag in NATIVE_BF16_FLAGS if flag in cpu_flags()]
    if native:
        return "bf16", f"CPU has {'/'.join(native)} (native bf16)"
    return "fp32", f"CPU has no {'/'.join(NATIVE_BF16_FLAGS)} (bf16 would be emulated)"


def precision_option(requested: str = "auto", trainer: str = "cpu") -> str:
    """The ``pico_lab_precision`` resolver: the option (fp32 | bf16) of ``conf/precision/<part>/`` to compose."""
    return choose_precision(str(requested), str(trainer))[0]


def runs_on_cpu(cfg: DictConfig) -> bool:
    accelerator = str(OmegaConf.select(cfg, "trainer.accelerator", default="auto"))
    if accelerator == "auto":
        import torch

        return not torch.cuda.is_available()
    return accelerator == "cpu"


def bf16_keys(cfg: DictConfig) -> list[str]:
    """The dotted keys of ``cfg`` whose value asks for bf16 (``precision: bf16``, ``bf16-mixed``, ...); not
    ``hydra`` (its ``runtime.choices`` record the request, not what runs)."""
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

    walk({k: v for k, v in OmegaConf.to_container(cfg, resolve=False).items() if k != "hydra"}, "")
    return found


def _choices(cfg: DictConfig) -> dict:
    """The config group choices of this run (``hydra.runtime.choices``): in ``cfg`` or, in an app, Hydra's."""
    choices = OmegaConf.select(cfg, "hydra.runtime.choices")
    if choices is None:
        from hydra.core.hydra_config import HydraConfig

        choices = HydraConfig.get().runtime.choices if HydraConfig.initialized() else {}
    return dict(choices)


def log_precision(cfg: DictConfig) -> bool:
    """Log the precision ``precision=`` chose and why; warn (True) when a key asks for bf16 that this CPU emulates."""
    choices = _choices(cfg)
    requested = str(choices.get("precision") or "auto")
    chosen, why = choose_precision(requested, str(choices.get("trainer") or "cpu"))
    log.info("precision %s → %s: %s", requested, chosen, why)
    keys = bf16_keys(cfg)
    if not keys or not runs_on_cpu(cfg) or cpu_has_native_bf16():
        return False
    log.warning(
        "%s ask%s for bf16, which this CPU (no %s) emulates several times slower than fp32 "
        "(8x for a ViT-S linear layer on an AVX2 host); precision=auto chooses fp32 here",
        ", ".join(keys), "s" if len(keys) == 1 else "", "/".join(NATIVE_BF16_FLAGS),
    )
    return True
