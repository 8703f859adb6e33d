"""Suite ``roofline``: each phase's arithmetic rate as a fraction of this machine's own dense GEMM rate.

Phases, for PiCo (``model=pico``) and Dinomaly (``model=dinomaly``) built from their configs at the precision the
run resolved (:func:`pico_lab.bench.run_precision`): one training step on the main job's batch
(``data.batch_size`` = 16 images at 224 px; AdamW on the trainable stages, Stage I frozen as after its
pre-training) with the feature cache off (the frozen encoder runs) and with a warm cache (the encoder's features
are read back: :mod:`pico_lab.backbones.cache`), and one test batch (``data.eval_batch_size`` = 32 images,
``predict``: maps at 256 px and scores). FLOPs are counted by ``torch.utils.flop_counter.FlopCounterMode`` (matrix
products and convolutions, forward and backward; element-wise work counts 0), seconds are the best warm round
(:mod:`pico_lab.bench.timing`).

The reference is measured in the same run, same precision, same threads: the best of >= 5 warm ``torch.mm`` at the
model's largest ``nn.Linear`` shape (its rows as the model calls it) and at 2048³, and one 2048³ product before
every timed round of a phase (:func:`~pico_lab.bench.timing.time_interleaved`); the best of all of them is the
"dense GEMM rate" a phase is divided by. Interleaved because a shared host's rate wanders: on the 2-core AVX2 host
2048³ products ran at 12–41 GFLOP/s within 40 s with nothing else of ours running, and a reference taken only at
the start had made a training step look 1.05x faster than dense GEMM. A fraction above 1 is an error (the count or
the timing is wrong). Beside it, the theoretical peak
threads × FLOP/cycle × clock: FLOP/cycle from the CPU flags (fp32: AVX-512 64, AVX2 + FMA 32, AVX 16 per core;
bf16: AMX 2048, AVX-512-BF16 128, else emulated at the fp32 figure), the clock from ``lscpu``'s max MHz where it
says one, else ``/proc/cpuinfo``'s current "cpu MHz" — approximate (boost, throttling and a VM's reported clock
differ). Rows below ``bench.roofline.profile_below`` (0.6) carry the top operators (self CPU time,
``torch.profiler``) of the counted call, which is also the warm-up, listed under the table in bench.md.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

import torch
from omegaconf import DictConfig
from torch import nn
from torch.utils.flop_counter import FlopCounterMode

from pico_lab.bench import autocast, run_precision
from pico_lab.bench.timing import Repeats, time_interleaved, time_until_settled, timing_columns
from pico_lab.hardware import cpu_flags
from pico_lab.registry import register

#: Matrix products this suite's GEMM reference needs at least (the brief of a roofline: best of >= 5).
MIN_GEMM_ROUNDS = 5


class RooflineError(RuntimeError):
    """A phase ran faster than the machine's dense GEMM rate: its FLOP count or its timing is wrong."""


def count_flops(fn: Callable[[], object]) -> int:
    """FLOPs of one call of ``fn`` as ``FlopCounterMode`` counts them (a Linear of (m, k) -> (m, n): 2·m·k·n)."""
    with FlopCounterMode(display=False) as counter:
        fn()
    return int(counter.get_total_flops())


def counted_and_profiled(fn: Callable[[], object], count: int) -> tuple[int, str]:
    """(FLOPs, top operators) of one call of ``fn``, counted and profiled in the same call (one call fewer to time:
    the counter's own work runs in Python dispatch, outside the operators' self CPU time)."""
    from torch.profiler import ProfilerActivity, profile

    with profile(activities=[ProfilerActivity.CPU]) as prof:
        flops = count_flops(fn)
    return flops, top_operators(prof, count)


@contextmanager
def linear_shapes(model: nn.Module) -> Iterator[list[tuple[int, int, int]]]:
    """While open, the ``(m, k, n)`` of every matrix product an ``nn.Linear`` of ``model`` computes (its rows as the
    model calls it), in call order."""
    shapes: list[tuple[int, int, int]] = []

    def record(module: nn.Linear, args) -> None:
        shapes.append((args[0].numel() // module.in_features, module.in_features, module.out_features))

    hooks = [m.register_forward_pre_hook(record) for m in model.modules() if isinstance(m, nn.Linear)]
    try:
        yield shapes
    finally:
        for hook in hooks:
            hook.remove()


def largest(shapes: list[tuple[int, int, int]], model: nn.Module) -> tuple[int, int, int]:
    """The largest product of ``shapes`` (from :func:`linear_shapes` of ``model``)."""
    if not shapes:
        raise ValueError(f"{type(model).__name__} called no nn.Linear: no GEMM shape to compare with")
    return max(shapes, key=lambda s: s[0] * s[1] * s[2])


def gemm(m: int, k: int, n: int, precision: str) -> Callable[[], object]:
    """One warm ``(m, k) @ (k, n)`` product at ``precision`` (its operands made once; the first call made here)."""
    dtype = torch.bfloat16 if precision == "bf16" else torch.float32
    generator = torch.Generator().manual_seed(0)
    a = torch.rand(m, k, generator=generator).to(dtype)
    b = torch.rand(k, n, generator=generator).to(dtype)

    def product() -> object:
        with torch.no_grad():
            return torch.mm(a, b)

    product()  # warm-up
    return product


def gemm_rate(m: int, k: int, n: int, precision: str, rule: Repeats) -> tuple[float, list[float]]:
    """(FLOP/s, seconds per round) of the best warm ``(m, k) @ (k, n)`` at ``precision``."""
    seconds = time_until_settled(gemm(m, k, n, precision), rule)
    return 2 * m * k * n / min(seconds), seconds


def flop_per_cycle(flags: frozenset[str], precision: str) -> tuple[int, str]:
    """(FLOP per cycle per core, which instructions) of a dense product at ``precision`` on a CPU with ``flags``."""
    if precision == "bf16":
        if "amx_bf16" in flags:
            return 2048, "AMX-BF16 (1024 multiply-adds per cycle)"
        if "avx512_bf16" in flags:
            return 128, "AVX-512-BF16 (2 x 32 bf16 pairs per cycle)"
    if "avx512f" in flags:
        fp32 = 64, "AVX-512 + FMA (2 x 16 fp32 multiply-adds per cycle)"
    elif "avx2" in flags and "fma" in flags:
        fp32 = 32, "AVX2 + FMA (2 x 8 fp32 multiply-adds per cycle)"
    elif "avx" in flags:
        fp32 = 16, "AVX (8-wide add + 8-wide multiply per cycle)"
    else:
        fp32 = 8, "SSE (4-wide add + 4-wide multiply per cycle)"
    if precision == "bf16":
        return fp32[0], f"bf16 emulated through fp32: {fp32[1]}"
    return fp32


def clock_mhz() -> tuple[float, str]:
    """(MHz, where it came from): ``lscpu``'s "CPU max MHz" where it reports one, else ``/proc/cpuinfo``'s
    "cpu MHz" of the first CPU (the current clock); ``(nan, "unknown")`` where neither says."""
    if shutil.which("lscpu"):
        out = subprocess.run(["lscpu"], capture_output=True, text=True, check=False).stdout
        found = re.search(r"^CPU max MHz:\s*([\d.]+)", out, re.MULTILINE)
        if found:
            return float(found.group(1)), "lscpu CPU max MHz"
    try:
        found = re.search(r"^cpu MHz\s*:\s*([\d.]+)", Path("/proc/cpuinfo").read_text(), re.MULTILINE)
    except OSError:
        found = None
    if found:
        return float(found.group(1)), "/proc/cpuinfo cpu MHz (current clock)"
    return float("nan"), "unknown"


def top_operators(prof, count: int) -> str:
    """The ``count`` operators of a ``torch.profiler`` run with the most self CPU time, with their share of it."""
    # PythonDispatchMode: the FLOP counter's own dispatch, not the model's
    events = [e for e in prof.key_averages() if e.self_cpu_time_total > 0 and e.key != "PythonDispatchMode"]
    total = sum(e.self_cpu_time_total for e in events) or 1.0
    events.sort(key=lambda e: e.self_cpu_time_total, reverse=True)
    return "; ".join(f"{e.key} {100 * e.self_cpu_time_total / total:.0f} %" for e in events[:count])


def fraction_of(flops: int, seconds: float, reference: float, what: str) -> float:
    """``flops / seconds / reference``; above 1 raises :class:`RooflineError` naming ``what``."""
    fraction = flops / seconds / reference
    if fraction > 1:
        raise RooflineError(
            f"roofline {what}: {flops / 1e9:.2f} GFLOP in {seconds:.3f} s is {fraction:.2f}x the dense GEMM rate "
            f"({reference / 1e9:.1f} GFLOP/s): the FLOP count or the timing is wrong"
        )
    return fraction


def _phases(
    model, precision: str, batch_size: int, eval_batch_size: int, size: int
) -> dict[str, tuple[Callable[[], None], Callable[[], None]]]:
    """The timed phases of ``model`` (a pipeline from the configs), in this order: label -> (the timed function of no
    arguments, the call that is counted, profiled and warms it up). The uncached step's counted call runs with the
    feature cache on and empty: the encoder runs as in an uncached step (the same FLOPs; its features are stored on
    the way), so the cached step that follows reads a filled cache without a call of its own to fill it."""
    from pico_lab.bench.training_suite import _batches, _for_training

    train_batch = _batches(1, batch_size, size)[0]
    test_batch = _batches(1, eval_batch_size, size)[0]
    optimizer = _for_training(model)

    def train_step(cached: bool) -> Callable[[], None]:
        def step() -> None:
            model.train()
            model.use_feature_cache = cached
            with autocast(precision):
                loss = sum(model.compute_losses(train_batch, 0).values())
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()

        return step

    def test() -> None:
        model.eval()
        with torch.no_grad(), autocast(precision):
            model.predict(test_batch)

    uncached, cached = train_step(False), train_step(True)
    return {
        f"training step, uncached features ({batch_size} images, {size} px)": (uncached, cached),  # fills the cache
        f"training step, cached features ({batch_size} images, {size} px)": (cached, cached),
        f"test batch ({eval_batch_size} images, {size} px)": (test, test),
    }


@register("bench", "roofline")
def roofline(cfg: DictConfig) -> list[dict]:
    from pico_lab.bench.inference_suite import _model
    from pico_lab.configs import compose_config

    settings = cfg.bench.roofline
    models = list(settings.models)
    profile_below = float(settings.profile_below)
    top = int(settings.top_operators)
    precision = run_precision(cfg)
    rule = Repeats.from_cfg(cfg)
    gemm_rule = Repeats.from_cfg(cfg, at_least=MIN_GEMM_ROUNDS)
    threads = torch.get_num_threads()
    flags = cpu_flags()
    per_cycle, instructions = flop_per_cycle(flags, precision)
    mhz, clock_source = clock_mhz()
    context = {"suite": "roofline", "precision": precision, "threads": threads}
    square, square_seconds = gemm_rate(2048, 2048, 2048, precision, gemm_rule)
    square_product, square_flops = gemm(2048, 2048, 2048, precision), 2 * 2048**3
    best_gemm = square  # the best dense rate seen so far in this run: every phase's reference
    rows = [
        {
            **context,
            "name": f"theoretical peak: {threads} threads x {per_cycle} FLOP/cycle ({instructions}) x "
            f"{mhz:.0f} MHz ({clock_source}; approximate)",
            "value": round(threads * per_cycle * mhz / 1e3, 1),
            "unit": "GFLOP/s",
        },
        {
            **context,
            "name": f"dense GEMM 2048 x 2048 x 2048 ({precision}), best warm round",
            "value": round(square / 1e9, 1),
            "unit": "GFLOP/s",
            **timing_columns(square_seconds, gemm_rule),
        },
    ]
    for name in models:
        composed = compose_config([f"model={name}", f"precision={precision}"])
        batch_size = int(composed.data.batch_size)
        eval_batch_size = int(composed.data.get("eval_batch_size") or batch_size)
        size = int(composed.model.get("input_size") or composed.data.image_size)
        model = _model(cfg, [f"model={name}"])
        phases = _phases(model, precision, batch_size, eval_batch_size, size)
        test_label, (test_phase, _) = list(phases.items())[-1]
        # the test batch's counted call (its warm-up too) also gives the largest linear shape: no extra call
        with linear_shapes(model) as shapes:
            counted = {test_label: counted_and_profiled(test_phase, top)}
        m, k, n = largest(shapes, model)
        shaped, shaped_seconds = gemm_rate(m, k, n, precision, gemm_rule)
        best_gemm = max(best_gemm, shaped)
        rows.append(
            {
                **context,
                "name": f"{name}: dense GEMM at its largest linear {m} x {k} x {n} ({precision}), best warm round",
                "value": round(shaped / 1e9, 1),
                "unit": "GFLOP/s",
                **timing_columns(shaped_seconds, gemm_rule),
            }
        )
        for phase, (fn, counted_call) in phases.items():
            flops, operators = counted.get(phase) or counted_and_profiled(counted_call, top)  # also the warm-up
            seconds, gemm_seconds = time_interleaved(fn, square_product, rule)
            reference = best_gemm = max(best_gemm, square_flops / min(gemm_seconds))
            what = f"{name}: {phase}"
            fraction = fraction_of(flops, min(seconds), reference, what)
            row = {
                **context,
                "name": f"{what}, of the dense GEMM rate ({reference / 1e9:.1f} GFLOP/s)",
                "value": round(fraction, 3),
                "unit": "fraction (≤ 1)",
                "gflop": round(flops / 1e9, 2),
                "seconds": round(min(seconds), 3),
                "gflop_per_s": round(flops / min(seconds) / 1e9, 1),
                **timing_columns(seconds, rule),
            }
            if fraction < profile_below:
                row["top_ops"] = operators
            rows.append(row)
        model.release_feature_cache()
    rows.append(
        {
            **context,
            "name": f"dense GEMM ({precision}), best of every product of this run (the last phase's reference)",
            "value": round(best_gemm / 1e9, 1),
            "unit": "GFLOP/s",
        }
    )
    return rows
