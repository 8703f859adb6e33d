"""``precision=auto|fp32|bf16``: bf16 only where the hardware runs it natively, and the chosen value in the config.

CPU flags are faked with ``PICO_LAB_CPU_FLAGS`` and the GPU with a monkeypatched ``hardware.cuda_capability``, so
every test runs the same on any host.
"""

from __future__ import annotations

import logging
from pathlib import Path

import pytest
import torch
from omegaconf import OmegaConf

from pico_lab import CONF_DIR, hardware
from pico_lab.backbones.cache import FeatureCache
from pico_lab.configs import compose_config, group_options

AVX2 = "fpu sse4_2 avx avx2 fma"
AMX = f"{AVX2} avx512f avx512bw amx_tile amx_bf16"
AVX512_BF16 = f"{AVX2} avx512f avx512bw avx512_bf16"
AVX512 = f"{AVX2} avx512f avx512bw avx512vl avx512_vnni"  # Cascade Lake: AVX-512, bf16 emulated
REFERENCE = CONF_DIR.parent / "outputs" / "reference"


@pytest.fixture
def flags(monkeypatch):
    """Fake this host's CPU flags; no GPU unless a test says so."""
    monkeypatch.setattr(hardware, "cuda_capability", lambda: None)
    return lambda value: monkeypatch.setenv(hardware.CPU_FLAGS_ENV, value)


def _compose(overrides, tmp_path):
    return compose_config([*overrides, f"paths.output_dir={tmp_path}", f"paths.root_dir={tmp_path}"])


def _precisions(cfg) -> tuple:
    return OmegaConf.select(cfg, "model.backbone.precision"), cfg.trainer.precision


@pytest.mark.parametrize(
    "cpu,expected",
    [(AMX, "bf16"), (AVX512_BF16, "bf16"), (AVX512, "fp32"), (AVX2, "fp32"), ("", "fp32")],
    ids=["amx_bf16", "avx512_bf16", "avx512f_only", "avx2_only", "no_flags"],
)
def test_auto_follows_the_cpu_flags(flags, cpu, expected, tmp_path):
    flags(cpu)
    assert OmegaConf.create({"p": "${pico_lab_precision:auto,cpu}"}).p == expected  # the resolver itself
    trainer = {"bf16": "bf16-mixed", "fp32": 32}[expected]
    assert _precisions(_compose([], tmp_path)) == (expected, trainer)  # and what the default config composes


def test_auto_follows_the_gpu_when_the_trainer_uses_one(flags, monkeypatch, tmp_path):
    for capability, cpu, expected in [((8, 0), AVX2, ("bf16", "bf16-mixed")), ((7, 5), AMX, ("fp32", 32))]:
        flags(cpu)  # the GPU decides, not the CPU
        monkeypatch.setattr(hardware, "cuda_capability", lambda capability=capability: capability)
        assert _precisions(_compose(["trainer=gpu"], tmp_path)) == expected, capability


def test_a_cpu_trainer_never_asks_the_gpu(flags, monkeypatch, tmp_path):
    flags(AVX2)

    def no_cuda():
        raise AssertionError("torch.cuda consulted for trainer=cpu")

    monkeypatch.setattr(hardware, "cuda_capability", no_cuda)
    assert _precisions(_compose([], tmp_path)) == ("fp32", 32)


@pytest.mark.parametrize(
    "cpu,overrides,expected",
    [
        (AMX, ["precision=fp32"], ("fp32", 32)),
        (AVX2, ["precision=bf16"], ("bf16", "bf16-mixed")),
        (AVX2, ["model.backbone.precision=bf16"], ("bf16", 32)),
        (AVX2, ["trainer.precision=bf16-mixed"], ("fp32", "bf16-mixed")),
        (AVX2, ["precision=bf16", "model.backbone.precision=fp32", "trainer.precision=32"], ("fp32", 32)),
    ],
)
def test_an_explicit_precision_wins_over_auto(flags, cpu, overrides, expected, tmp_path):
    flags(cpu)
    assert _precisions(_compose(overrides, tmp_path)) == expected


def _values(node, prefix=""):
    if isinstance(node, dict):
        for key, value in node.items():
            yield from _values(value, f"{prefix}{key}.")
    elif isinstance(node, list):
        for index, value in enumerate(node):
            yield from _values(value, f"{prefix}{index}.")
    else:
        yield prefix.rstrip("."), node


def _bf16_or_auto_left(cfg) -> list[str]:
    job = OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)
    return [k for k, v in _values(job) if str(v).startswith("bf16") or v == "auto" and "precision" in k]


@pytest.mark.parametrize("model", group_options("model"))
def test_no_bf16_in_any_model_on_an_avx2_cpu(flags, model, tmp_path):
    flags(AVX2)
    assert not _bf16_or_auto_left(_compose([f"model={model}"], tmp_path)), f"model={model}"


@pytest.mark.parametrize("experiment", group_options("experiment"))
def test_no_bf16_in_any_experiment_on_an_avx2_cpu(flags, experiment, tmp_path):
    """Each experiment with the model it names. A model's precision keys come from its own config and the run's
    ``precision=`` group; an experiment changes them only through keys it writes, which this composition resolves
    (every model x experiment pair: the slow test below)."""
    flags(AVX2)
    assert not _bf16_or_auto_left(_compose([f"+experiment={experiment}"], tmp_path)), f"+experiment={experiment}"


@pytest.mark.slow
def test_no_bf16_in_any_model_x_experiment_pair_on_an_avx2_cpu(flags, tmp_path):
    """Every model with every experiment (about 90 compositions, a minute here): the two tests above in the quick
    tier, this one in the full suite, for an experiment that writes a key only some models resolve to bf16."""
    flags(AVX2)
    left = {}
    for experiment in group_options("experiment"):
        for model in group_options("model"):
            found = _bf16_or_auto_left(_compose([f"+experiment={experiment}", f"model={model}"], tmp_path))
            if found:
                left[f"+experiment={experiment} model={model}"] = found
    assert not left, f"bf16 or auto left after resolution: {left}"


def _cache_namespace(cfg) -> str:
    stub = torch.nn.Module()
    stub.name, stub.layers, stub.precision = "stub", list(cfg.model.backbone.layers), cfg.model.backbone.precision
    return FeatureCache(stub).namespace


def test_the_feature_cache_key_is_the_resolved_precision(flags, tmp_path):
    flags(AMX)
    native = _cache_namespace(_compose([], tmp_path))
    flags(AVX2)
    emulated = _cache_namespace(_compose([], tmp_path))
    assert emulated != native  # an fp32 run never reads features an auto-bf16 run cached, nor the reverse
    assert _cache_namespace(_compose(["precision=fp32"], tmp_path)) == emulated


@pytest.mark.parametrize(
    "cpu,message",
    [
        (AVX2, "precision auto → fp32: CPU has no amx_bf16/avx512_bf16 (bf16 would be emulated)"),
        (AMX, "precision auto → bf16: CPU has amx_bf16 (native bf16)"),
    ],
)
def test_the_start_line_says_what_was_chosen_and_why(flags, cpu, message, caplog, tmp_path):
    flags(cpu)
    with caplog.at_level(logging.INFO, logger=hardware.__name__):
        assert not hardware.log_precision(_compose([], tmp_path))
    assert [r.getMessage() for r in caplog.records] == [message]


@pytest.mark.parametrize(
    "overrides,keys",
    [
        (["precision=bf16"], "model.backbone.precision, trainer.precision ask for bf16"),
        (["model.backbone.precision=bf16"], "model.backbone.precision asks for bf16"),
    ],
)
def test_bf16_asked_for_on_an_emulating_cpu_warns(flags, overrides, keys, caplog, tmp_path):
    flags(AVX512)
    with caplog.at_level(logging.INFO, logger=hardware.__name__):
        assert hardware.log_precision(_compose(overrides, tmp_path))
    (warning,) = [r for r in caplog.records if r.levelno == logging.WARNING]
    assert warning.getMessage().startswith(keys) and "precision=auto chooses fp32" in warning.getMessage()


def test_no_warning_where_bf16_is_native_or_not_asked_for(flags, caplog, tmp_path):
    flags(AMX)
    with caplog.at_level(logging.WARNING, logger=hardware.__name__):
        assert not hardware.log_precision(_compose(["precision=bf16"], tmp_path))
        flags(AVX2)
        assert not hardware.log_precision(_compose([], tmp_path))
    assert not caplog.records


def _committed_jobs() -> list[Path]:
    """One job of each override set but the seed in the committed comparison and ablation sweeps."""
    jobs: dict[tuple, Path] = {}
    for sweep in ("ablation", "baselines"):
        for path in sorted((REFERENCE / sweep).glob("*/.hydra/overrides.yaml")):
            kind = tuple(sorted(o for o in OmegaConf.load(path) if not str(o).startswith("seed=")))
            jobs.setdefault((sweep, kind), path.parent.parent)
    return list(jobs.values())


@pytest.mark.parametrize("job", _committed_jobs(), ids=lambda p: f"{p.parent.name}/{p.name}")
def test_committed_jobs_compose_to_their_recorded_precision(flags, job, tmp_path):
    """A committed job's overrides give back its recorded precision: the fp32 jobs name it (and ``auto`` on their
    AVX2 host now composes the same values, so they match a new run there), the bf16 ones were the old default (now
    ``auto`` on a host with native bf16); on an AVX2 host those compose to fp32, so ``reuse`` does not take a bf16
    job for an fp32 run."""
    overrides = [str(o) for o in OmegaConf.load(job / ".hydra" / "overrides.yaml")]
    recorded = _precisions(OmegaConf.load(job / ".hydra" / "config.yaml"))
    auto = [o for o in overrides if not o.startswith(("model.backbone.precision=", "trainer.precision="))]
    flags(AVX2)
    if auto != overrides:  # the fp32 jobs
        assert _precisions(_compose(overrides, tmp_path)) == recorded == ("fp32", 32)
        assert _precisions(_compose(auto, tmp_path)) == recorded
    else:
        assert _precisions(_compose(overrides, tmp_path)) == ("fp32" if recorded[0] else None, 32)
        assert recorded[1] == "bf16-mixed"
        flags(AMX)
        assert _precisions(_compose(overrides, tmp_path)) == recorded
