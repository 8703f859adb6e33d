"""Memory handed back: the command re-run under tcmalloc, large freed blocks at once (the pinned mmap threshold), and
between phases: no predictions file stays mapped, no optimiser state into testing."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch
from torch import nn

from pico_lab import memory
from pico_lab.evaluation.evaluate import evaluate_defect_types, evaluate_predictions
from pico_lab.evaluation.predictions import Predictions, PredictionWriter, load_predictions
from pico_lab.memory import pin_mmap_threshold, release_training_state
from pico_lab.models.attention import Mlp, _linear_attention, linear_attention
from tests.test_evaluator import _outputs


def _mapped(path: Path) -> bool:
    return str(path.resolve()) in Path("/proc/self/maps").read_text()


def test_evaluation_leaves_no_predictions_file_mapped(tmp_path) -> None:
    writer = PredictionWriter(tmp_path)
    writer.append(_outputs([f"p{i}" for i in range(6)], ["007"] * 3 + ["NG_1"] * 3, [0, 0, 0, 1, 1, 1]))
    writer.close()
    predictions = load_predictions(tmp_path)
    metrics = evaluate_predictions(predictions)
    assert metrics["mean"]["O-AUROC"] is not None
    assert predictions.maps.shape == (6, 8, 8)  # readable on demand ...
    assert not _mapped(tmp_path / "maps.npy") and not _mapped(tmp_path / "masks.npy")  # ... mapped only meanwhile


def test_image_level_metrics_read_no_maps(tmp_path, monkeypatch) -> None:
    """The per-type pooled O-AUROC ranks scores only: it must not read (and hold) every class's maps."""
    writer = PredictionWriter(tmp_path)
    writer.append(_outputs([f"p{i}" for i in range(6)], ["007"] * 3 + ["NG_1"] * 3, [0, 0, 0, 1, 1, 1]))
    writer.close()
    predictions = load_predictions(tmp_path)
    read_pixels = []
    arrays = Predictions.arrays

    def recording(self, *args, **kwargs):
        result = arrays(self, *args, **kwargs)
        read_pixels.append(result.has("anomaly_map") or result.has("mask"))
        return result

    monkeypatch.setattr(Predictions, "arrays", recording)
    scores_only = predictions.arrays(fields=("pred_score", "label"))
    assert read_pixels == [False] and not scores_only.has("anomaly_map")
    result = evaluate_defect_types(predictions, {("Ring", "NG_1"): "bump"})
    assert result["bump"]["O-AUROC-pooled"] is not None and result["bump"]["AUPRO"] is not None
    assert read_pixels == [False, True, False]  # per class (pixel metrics) reads them; the pooled block never


def test_release_training_state_drops_moments_and_gradients() -> None:
    module = nn.Sequential(nn.Linear(4, 8), nn.GELU(), nn.Linear(8, 1))
    optimizer = torch.optim.AdamW(module.parameters(), lr=1e-3)
    module(torch.randn(5, 4)).square().mean().backward()
    optimizer.step()
    assert len(optimizer.state) == 4 and all(p.grad is not None for p in module.parameters())
    release_training_state(SimpleNamespace(optimizers=[optimizer]), module)
    assert len(optimizer.state) == 0 and all(p.grad is None for p in module.parameters())


def _saved_activation_bytes(fn, module: nn.Module) -> int:
    """Bytes of the distinct storages autograd keeps for backward while ``fn()`` runs, weights (and
    autocast's copies of them) left out: what grows with the batch."""
    storages: dict[int, int] = {}
    weight_shapes = {tuple(p.shape) for p in module.parameters()}

    def pack(t: torch.Tensor) -> torch.Tensor:
        if tuple(t.shape) not in weight_shapes:
            storages[t.untyped_storage().data_ptr()] = t.untyped_storage().nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        fn()
    return sum(storages.values())


@pytest.mark.parametrize("autocast", [False, True])
def test_mlp_recomputes_gelu_with_the_plain_modules_values_and_gradients(autocast: bool) -> None:
    torch.manual_seed(0)
    mlp = Mlp(32, 128)
    x = torch.randn(2, 24, 32, requires_grad=True)  # 48 tokens: no activation shares a weight's shape
    x_plain = x.detach().clone().requires_grad_(True)
    grads = {}
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        fused = mlp(x)
        plain = mlp.fc2(mlp.act(mlp.fc1(x_plain)))
    assert fused.dtype == plain.dtype == (torch.bfloat16 if autocast else torch.float32)
    assert torch.equal(fused, plain)
    weight = torch.randn(fused.shape)
    for name, out, inp in (("fused", fused, x), ("plain", plain, x_plain)):
        mlp.zero_grad()
        (out.float() * weight).sum().backward()
        grads[name] = [inp.grad] + [p.grad.clone() for p in mlp.parameters()]
    for a, b in zip(grads["fused"], grads["plain"]):
        assert a.dtype == b.dtype and torch.allclose(a, b, rtol=1e-5, atol=1e-6)
    x_plain.grad = None
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=autocast):
        kept_fused = _saved_activation_bytes(lambda: mlp(x), mlp)
        kept_plain = _saved_activation_bytes(lambda: mlp.fc2(mlp.act(mlp.fc1(x_plain))), mlp)
    gelu_output = fused.shape[0] * fused.shape[1] * 128 * fused.element_size()  # what the recompute leaves out
    assert kept_fused == kept_plain - gelu_output


def test_linear_attention_keeps_only_its_inputs_for_backward() -> None:
    torch.manual_seed(0)
    qkv = [torch.randn(2, 4, 48, 8, requires_grad=True) for _ in range(3)]
    plain_qkv = [t.detach().clone().requires_grad_(True) for t in qkv]
    with torch.autocast("cpu", dtype=torch.bfloat16):
        recomputed = linear_attention(*qkv, eps=1e-6)
        plain = _linear_attention(*plain_qkv, eps=1e-6)
    assert torch.equal(recomputed, plain)
    weight = torch.randn(recomputed.shape)
    (recomputed.float() * weight).sum().backward()
    (plain.float() * weight).sum().backward()
    for a, b in zip(qkv, plain_qkv):
        assert torch.equal(a.grad, b.grad)
    fresh = [t.detach().clone().requires_grad_(True) for t in qkv]
    kept = _saved_activation_bytes(lambda: linear_attention(*fresh, eps=1e-6), nn.Module())
    kept_plain = _saved_activation_bytes(lambda: _linear_attention(*fresh, eps=1e-6), nn.Module())
    assert kept == 3 * qkv[0].numel() * 4 < kept_plain  # q, k, v (fp32 here) and nothing else


# A child process (its allocator state is its own): raise glibc's dynamic threshold with one freed 8 MiB block,
# allocate 80 blocks of 6 MiB (a training step's activations), each followed by a small block that stays (the
# step's small tensors), free the large ones, print the resident MiB that stayed.
CHILD = """
import ctypes, sys
libc = ctypes.CDLL("libc.so.6")
libc.malloc.restype = ctypes.c_void_p
libc.malloc.argtypes = [ctypes.c_size_t]
libc.free.argtypes = [ctypes.c_void_p]
def rss():
    return int(next(l for l in open("/proc/self/status") if l.startswith("VmRSS")).split()[1]) // 1024
if sys.argv[1] == "pinned":
    from pico_lab.memory import pin_mmap_threshold  # (imported only here: its imports leave the heap elsewhere)
    assert pin_mmap_threshold()
libc.free(libc.malloc(8 << 20))
before = rss()
blocks, small = [], []
for _ in range(80):
    blocks.append(libc.malloc(6 << 20))
    ctypes.memset(blocks[-1], 1, 6 << 20)
    small.append(libc.malloc(1024))
for b in blocks:
    libc.free(b)
print(rss() - before)
"""


def _kept_mib(mode: str) -> int:
    env = {k: v for k, v in os.environ.items() if not k.startswith("MALLOC_")}
    out = subprocess.run([sys.executable, "-c", CHILD, mode], capture_output=True, text=True, env=env, check=True)
    return int(out.stdout.strip())


@pytest.mark.skipif(not sys.platform.startswith("linux") or not os.path.exists("/proc/self/status"),
                    reason="glibc and /proc only")
def test_a_pinned_threshold_returns_freed_blocks_that_the_dynamic_one_keeps():
    assert _kept_mib("dynamic") > 300  # the control: glibc's default keeps the freed heap blocks resident
    assert _kept_mib("pinned") < 50


def test_a_threshold_the_user_set_wins(monkeypatch):
    monkeypatch.setenv("MALLOC_MMAP_THRESHOLD_", "65536")
    assert pin_mmap_threshold() is False


def _exec_under_tcmalloc(monkeypatch, library: str | None = memory.TCMALLOC_LIBRARY, fails: bool = False,
                         **env: str) -> list[tuple[str, list[str], str]]:
    """The ``execv`` calls of :func:`pico_lab.memory.exec_under_tcmalloc` on Linux with ``env``, the loader finding
    ``library``; each (path, argv, ``LD_PRELOAD`` then). The environment is restored after the test."""
    calls: list[tuple[str, list[str], str]] = []

    def execv(path: str, argv: list[str]) -> None:
        calls.append((path, list(argv), os.environ["LD_PRELOAD"]))
        if fails:
            raise OSError("exec failed")

    monkeypatch.setattr(memory.os, "execv", execv)
    monkeypatch.setattr(memory, "find_library", lambda name: library)
    monkeypatch.setattr(memory.sys, "platform", "linux")
    for key in ("PICO_LAB_ALLOCATOR", "LD_PRELOAD", "TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD"):
        monkeypatch.setenv(key, "x")  # recorded, so that what the function sets is undone
        monkeypatch.delenv(key)
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    memory.exec_under_tcmalloc()
    return calls


def test_the_command_is_started_again_under_tcmalloc_with_the_same_arguments(monkeypatch):
    (call,) = _exec_under_tcmalloc(monkeypatch)
    assert call == (sys.executable, sys.orig_argv, memory.TCMALLOC_LIBRARY)
    assert int(os.environ["TCMALLOC_LARGE_ALLOC_REPORT_THRESHOLD"]) >= 1 << 40  # no report of PatchCore's banks
    (call,) = _exec_under_tcmalloc(monkeypatch, LD_PRELOAD="libother.so")  # a user's other preload stays
    assert call[2] == f"{memory.TCMALLOC_LIBRARY} libother.so"


def test_no_second_start_where_the_user_chose_or_nothing_is_installed(monkeypatch):
    assert _exec_under_tcmalloc(monkeypatch, LD_PRELOAD="/usr/lib/libjemalloc.so.2") == []  # the user's allocator
    assert os.environ["LD_PRELOAD"] == "/usr/lib/libjemalloc.so.2"
    assert _exec_under_tcmalloc(monkeypatch, LD_PRELOAD=memory.TCMALLOC_LIBRARY) == []  # after its own exec
    assert _exec_under_tcmalloc(monkeypatch, PICO_LAB_ALLOCATOR="system") == []
    assert _exec_under_tcmalloc(monkeypatch, library=None) == []  # not installed
    assert "LD_PRELOAD" not in os.environ
    assert len(_exec_under_tcmalloc(monkeypatch, fails=True)) == 1  # an exec that fails: the run goes on as it was
    assert "LD_PRELOAD" not in os.environ or os.environ["LD_PRELOAD"] == ""
    with pytest.raises(SystemExit, match=r"^error: PICO_LAB_ALLOCATOR='tcmaloc': expected one of tcmalloc, system$"):
        _exec_under_tcmalloc(monkeypatch, PICO_LAB_ALLOCATOR="tcmaloc")


def test_the_allocator_is_read_from_the_processs_own_mappings():
    """This test process runs on the C library's malloc; a child started with tcmalloc preloaded says tcmalloc."""
    assert memory.allocator() in ("glibc", "system")
    if memory.find_library("tcmalloc_minimal") != memory.TCMALLOC_LIBRARY:
        pytest.skip("tcmalloc is not installed (apt-get install libtcmalloc-minimal4)")
    code = "from pico_lab.memory import allocator, pin_mmap_threshold; print(allocator(), pin_mmap_threshold())"
    env = {**os.environ, "LD_PRELOAD": memory.TCMALLOC_LIBRARY}
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env, check=True)
    assert out.stdout.split() == ["tcmalloc", "False"]  # glibc's mmap threshold means nothing under tcmalloc
