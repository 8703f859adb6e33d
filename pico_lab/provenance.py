"""Where a result came from: the ``provenance`` block of ``metrics.json`` (and of ``predictions/meta.json``).

A run's numbers are only comparable with what produced them: the command, the code (commit, and whether files
differed from it), the machine (CPU model, cores, the CPU flags that decide bf16, the GPU), the precision the run
resolved (never ``auto``: :mod:`pico_lab.hardware`), the library versions, when it ran, the wall time of each phase
(:class:`PhaseClock`) and the peak resident memory. Nothing here changes what a run computes; the block is not part
of the config, so ``reuse`` (which compares configs) and the sweep tables (which read named metrics) never see it.
"""

from __future__ import annotations

import os
import platform
import resource
import shlex
import subprocess
import sys
import time
from datetime import UTC, datetime
from pathlib import Path

import lightning as L
from omegaconf import DictConfig, OmegaConf

from pico_lab.hardware import cpu_flags

#: The CPU flags that decide a run's speed at each precision: native bf16 (``amx_bf16``, ``avx512_bf16``, see
#: :mod:`pico_lab.hardware`), AVX-512, and AVX2 / FMA (the fp32 kernels of a CPU without AVX-512).
RELEVANT_CPU_FLAGS = ("amx_bf16", "avx512_bf16", "avx512f", "avx2", "fma")
#: Folders of the checkout whose changes do not make the code dirty: run outputs (reference runs are committed
#: there and change while other runs go on).
NOT_CODE = ("outputs",)
PACKAGE_DIR = Path(__file__).resolve().parent


def command_line() -> str:
    """``python -m pico_lab`` and this run's overrides (Hydra's task overrides; a sweep job's own), shell-quoted."""
    from hydra.core.hydra_config import HydraConfig

    overrides = list(HydraConfig.get().overrides.task) if HydraConfig.initialized() else sys.argv[1:]
    return shlex.join(["python", "-m", "pico_lab", *overrides])


def _git(directory: Path, *args: str) -> str | None:
    try:
        done = subprocess.run(["git", *args], cwd=directory, capture_output=True, text=True, timeout=20)
    except (OSError, subprocess.SubprocessError):
        return None
    return done.stdout if done.returncode == 0 else None


def code_version(package_dir: Path = PACKAGE_DIR) -> dict:
    """``{"commit": HEAD, "dirty": bool}`` of the git checkout that holds ``package_dir`` (this package), both
    ``None`` where it is not a tracked part of one (an installed wheel, git missing): a run never fails for it.

    Dirty: a tracked file differs from HEAD or an untracked file is there (a new plugin is code the run may have
    loaded), outside :data:`NOT_CODE`."""
    unknown = {"commit": None, "dirty": None}
    top = _git(package_dir, "rev-parse", "--show-toplevel")
    # the package must be tracked there: a virtual environment inside some other checkout is not that checkout's code
    if not top or _git(package_dir, "ls-files", "--error-unmatch", "--", "__init__.py") is None:
        return unknown
    root = Path(top.strip())
    head = (_git(root, "rev-parse", "HEAD") or "").strip()
    status = _git(root, "status", "--porcelain", "--", ".", *(f":(exclude){p}" for p in NOT_CODE))
    if not head or status is None:
        return unknown
    return {"commit": head, "dirty": bool(status.strip())}


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), else what :mod:`platform` knows."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith(("model name", "Model")):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def usable_cores() -> int:
    """The cores this process may run on (its affinity: a container's or ``taskset``'s share), else all."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # macOS
        return os.cpu_count() or 1


def gpu() -> dict | None:
    """Name and compute capability of the first CUDA device, ``None`` without one."""
    import torch

    if not torch.cuda.is_available():
        return None
    major, minor = torch.cuda.get_device_capability(0)
    return {"name": torch.cuda.get_device_name(0), "capability": f"{major}.{minor}", "count": torch.cuda.device_count()}


def machine() -> dict:
    """CPU model, cores, the :data:`RELEVANT_CPU_FLAGS` (``PICO_LAB_CPU_FLAGS`` replaces the host's), GPU, and the
    malloc the process runs on (:func:`pico_lab.memory.allocator`: it decides the peak RSS, not the arithmetic)."""
    import torch

    from pico_lab.memory import allocator

    flags = cpu_flags()
    return {
        "cpu": cpu_model(),
        "cores": os.cpu_count(),
        "usable_cores": usable_cores(),
        "torch_threads": torch.get_num_threads(),
        "cpu_flags": {flag: flag in flags for flag in RELEVANT_CPU_FLAGS},
        "gpu": gpu(),
        "allocator": allocator(),
    }


def machine_line() -> str:
    """One log line: the machine a run's speed depends on (the precision has its own line: :mod:`pico_lab.hardware`)."""
    found = machine()
    flags = found["cpu_flags"]
    has = " ".join(f for f, on in flags.items() if on) or "none"
    lacks = " ".join(f for f, on in flags.items() if not on)
    device = found["gpu"]
    shown = f"GPU {device['name']} (compute capability {device['capability']})" if device else "no CUDA GPU"
    return (f"machine: {found['cpu']}, {found['usable_cores']} of {found['cores']} cores usable, "
            f"{found['torch_threads']} torch threads; CPU flags {has}{f' (not {lacks})' if lacks else ''}; {shown}; "
            f"malloc {found['allocator']}")


def resolved_precision(cfg: DictConfig, trainer: L.Trainer | None = None) -> dict:
    """The precision this run ran at: the backbone's (``model.backbone.precision``, ``None`` for a model without
    one) and the trainer's (Lightning's own name of it, e.g. ``32-true`` or ``bf16-mixed``)."""
    backbone = OmegaConf.select(cfg, "model.backbone.precision", default=None)
    trainer_precision = trainer.precision if trainer is not None else OmegaConf.select(cfg, "trainer.precision")
    return {"backbone": None if backbone is None else str(backbone),
            "trainer": None if trainer_precision is None else str(trainer_precision)}


def versions() -> dict:
    import torch

    return {"python": platform.python_version(), "torch": torch.__version__, "lightning": L.__version__}


def _mib(kilobytes: int) -> float:
    """``ru_maxrss`` in MiB: KiB on Linux, bytes on macOS."""
    return round(kilobytes / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)


def peak_rss(render_workers_mib: float | None = None) -> dict:
    """Peak resident memory of this process (``getrusage``), and of the largest render worker where the data set
    was rendered in worker processes (``data.render_processes`` > 1): the children's peak read right after the
    rendering, before any other child (data-loader workers, ``git``) ran. A forked child's figure counts the pages
    it shares with this process."""
    return {"self_mib": _mib(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss),
            "render_workers_mib": render_workers_mib}


def children_peak_mib() -> float:
    return _mib(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss)


def utc_now() -> str:
    return datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z")


class PhaseClock(L.Callback):
    """Wall time of a run's phases, in seconds: ``render`` (timed by the task around the data's preparation),
    ``stage_i_pretraining`` or ``fit`` (a training-free model's one pass) between the fit's start and its first
    step, ``estimate`` (:mod:`pico_lab.phase_estimate`), ``train`` (the fit loop), ``validation`` and ``test``
    (the test loop with the evaluator's metrics and figures). A phase that did not happen is absent.

    It is a callback so that the fit's own hooks mark the phases; ``started`` is when the task made it, and
    ``code`` the checkout's commit and dirty flag then: the code this run imported, not what the checkout holds
    when it ends (files edited while a long job runs would otherwise be credited to it).
    """

    def __init__(self) -> None:
        self.started, self.seconds = utc_now(), {}
        self.code = code_version()
        self.render_workers_mib: float | None = None  # set by the task after rendering in worker processes
        self._start = time.perf_counter()
        self._open: dict[str, float] = {}
        self._before_steps: str | None = None

    def start(self, phase: str) -> None:
        self._open[phase] = time.perf_counter()

    def stop(self, phase: str) -> None:
        begun = self._open.pop(phase, None)
        if begun is not None:
            self.seconds[phase] = round(self.seconds.get(phase, 0.0) + time.perf_counter() - begun, 2)

    def on_fit_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # called before the module's own on_fit_start, which pre-trains Stage I or fits a training-free model
        model = getattr(pl_module, "model", None)
        if getattr(model, "training_free", False) and not getattr(model, "fitted", True):
            self._before_steps = "fit"
        elif _pretrains_stage_i(model):
            self._before_steps = "stage_i_pretraining"
        if self._before_steps:
            self.start(self._before_steps)

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if self._before_steps:
            self.stop(self._before_steps)
        self.start("train")

    def on_train_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.stop("train")

    def on_validation_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if not trainer.sanity_checking:
            self.start("validation")

    def on_validation_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.stop("validation")

    def on_test_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.start("test")

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        self.stop("test")  # after on_test_epoch_end, where the evaluator computes the metrics

    @property
    def wall_seconds(self) -> float:
        return round(time.perf_counter() - self._start, 2)


def _pretrains_stage_i(model) -> bool:
    """Whether the pipeline's ``prepare`` will pre-train its Stage I (the condition of
    :meth:`pico_lab.models.pipeline.CanonicalizationPipeline.prepare`)."""
    stage = getattr(model, "photometric", None)
    return (hasattr(stage, "pretrain") and int(getattr(stage, "pretrain_steps", 0)) > 0
            and not bool(getattr(stage, "pretrained", True)))


def collect(cfg: DictConfig, trainer: L.Trainer | None, clock: PhaseClock, estimate: dict | None = None) -> dict:
    """The ``provenance`` block of this run (see the module docstring); ``estimate``: the phase estimate's
    seconds per phase (:mod:`pico_lab.phase_estimate`), ``None`` when it was off."""
    memory = peak_rss(clock.render_workers_mib)  # before git runs
    return {
        "command": command_line(),
        "code": clock.code,
        "machine": machine(),
        "precision": resolved_precision(cfg, trainer),
        "versions": versions(),
        "started_utc": clock.started,
        "ended_utc": utc_now(),
        "wall_seconds": clock.wall_seconds,
        "phase_seconds": dict(clock.seconds),
        "estimate_seconds": estimate,
        "peak_rss": memory,
    }
