"""The roofline suite's parts (FLOP count, the > 1 check, FLOP/cycle), adaptive repeats, and bench.json's machine.

Fast: a tiny Linear, fake timings and a fake suite; the suite itself runs under task=bench only.
"""

from __future__ import annotations

import json

import pytest
import torch
from omegaconf import OmegaConf

from pico_lab.bench import timing
from pico_lab.bench.roofline_suite import (
    RooflineError,
    count_flops,
    flop_per_cycle,
    fraction_of,
    largest,
    linear_shapes,
)
from pico_lab.bench.timing import Repeats, time_interleaved, time_until_settled, timing_columns
from pico_lab.errors import ConfigError


def test_linear_counts_two_m_n_k_flops() -> None:
    m, k, n = 5, 7, 3
    linear = torch.nn.Linear(k, n)
    x = torch.rand(m, k)
    assert count_flops(lambda: linear(x)) == 2 * m * k * n
    batched = torch.rand(2, m, k)  # rows of a (2, m, k) input: 2·m of them
    assert count_flops(lambda: linear(batched)) == 2 * (2 * m) * k * n
    with linear_shapes(linear) as shapes:
        linear(x), linear(batched)
    assert shapes == [(m, k, n), (2 * m, k, n)] and largest(shapes, linear) == (2 * m, k, n)
    linear(x)  # the hooks are gone once the block ends
    assert len(shapes) == 2
    with pytest.raises(ValueError, match="called no nn.Linear"):
        largest([], linear)


def test_backward_is_counted_too() -> None:
    linear = torch.nn.Linear(4, 6, bias=False)
    x = torch.rand(3, 4, requires_grad=True)
    # forward 2·3·4·6; backward: grad of the input and of the weight, the same again each
    assert count_flops(lambda: linear(x).sum().backward()) == 3 * 2 * 3 * 4 * 6


def test_a_fraction_above_one_raises() -> None:
    assert fraction_of(50, 1.0, 100.0, "x") == pytest.approx(0.5)
    assert fraction_of(100, 1.0, 100.0, "x") == pytest.approx(1.0)
    with pytest.raises(RooflineError, match="pico: test batch.*1.50x the dense GEMM rate"):
        fraction_of(150, 1.0, 100.0, "pico: test batch")


def test_flop_per_cycle_from_the_flags() -> None:
    avx2 = frozenset({"avx", "avx2", "fma"})
    assert flop_per_cycle(avx2, "fp32")[0] == 32
    assert flop_per_cycle(avx2 | {"avx512f"}, "fp32")[0] == 64
    assert flop_per_cycle(avx2, "bf16") == (
        32,
        "bf16 emulated through fp32: AVX2 + FMA (2 x 8 fp32 multiply-adds per cycle)",
    )
    assert flop_per_cycle(avx2 | {"avx512f", "amx_bf16"}, "bf16")[0] == 2048


def test_repeats_stop_when_the_fastest_rounds_agree() -> None:
    rule = Repeats(min_repeats=3, max_repeats=6, spread=0.05)
    seconds = [1.0, 1.2, 1.0, 1.02, 1.01, 1.0]
    stops = [n for n in range(1, len(seconds) + 1) if rule.settled(seconds[:n])]
    assert stops[0] == 4  # fastest three 1.0, 1.0, 1.02: 2 % apart (the slow 1.2 among them does not count)
    assert not rule.settled([1.0, 1.2, 1.0])  # the three fastest of three are 20 % apart
    assert not rule.settled([1.0, 1.0])  # the minimum holds even when two rounds agree
    assert not rule.settled([1.0, 1.3, 1.3, 1.3, 1.3])  # the best round is not confirmed yet
    assert rule.settled([1.0, 2.0, 1.0, 2.0, 1.3, 2.0])  # never agreeing: stops at the most rounds
    assert timing_columns([1.0, 1.2, 1.0, 1.02, 1.01], rule) == {"rounds": 5, "spread_%": 1.0}


def test_time_until_settled_on_fake_timings(monkeypatch: pytest.MonkeyPatch) -> None:
    durations = iter([2.0, 1.0, 1.03, 1.01, 9.0])  # the fifth round is never timed
    clock = {"now": 0.0, "start": True}

    def fake_clock() -> float:
        if not clock["start"]:
            clock["now"] += next(durations)
        clock["start"] = not clock["start"]
        return clock["now"]

    monkeypatch.setattr(timing.time, "perf_counter", fake_clock)
    calls: list[int] = []
    seconds = time_until_settled(lambda: calls.append(1), Repeats(3, 10, 0.05))
    assert seconds == pytest.approx([2.0, 1.0, 1.03, 1.01]) and len(calls) == 4


def test_interleaved_rounds_alternate_the_reference_and_settle_on_the_measured_call(monkeypatch) -> None:
    durations = iter([0.5, 2.0, 0.9, 1.0, 0.4, 1.01, 7.0])  # reference, fn, reference, fn, ...
    clock = {"now": 0.0, "calls": 0}

    def fake_clock() -> float:
        clock["calls"] += 1
        if clock["calls"] % 3 != 1:  # start, middle, end of a round: time passes after the first two
            clock["now"] += next(durations)
        return clock["now"]

    order: list[str] = []
    monkeypatch.setattr(timing.time, "perf_counter", fake_clock)
    seconds, reference = time_interleaved(lambda: order.append("fn"), lambda: order.append("ref"), Repeats(2, 9, 0.05))
    assert seconds == pytest.approx([2.0, 1.0, 1.01]) and reference == pytest.approx([0.5, 0.9, 0.4])
    assert order == ["ref", "fn"] * 3


def test_repeats_from_config_and_bad_values() -> None:
    cfg = OmegaConf.create({"bench": {"repeats": 7, "min_repeats": 2, "spread": 0.1}})
    assert Repeats.from_cfg(cfg) == Repeats(2, 7, 0.1)
    assert Repeats.from_cfg(cfg, at_least=5) == Repeats(5, 7, 0.1)
    assert Repeats.from_cfg(OmegaConf.create({"bench": {"repeats": 1, "min_repeats": 3}})) == Repeats(1, 1, 0.05)
    with pytest.raises(ConfigError, match="bench.min_repeats=4, bench.repeats=2"):
        Repeats(4, 2)


def test_bench_json_has_the_cpu_flags_and_the_resolved_precision(tmp_path, monkeypatch) -> None:
    from pico_lab.tasks import bench as bench_task

    rows = [{"suite": "fake", "name": "slow row", "value": 0.1, "unit": "fraction", "top_ops": "aten::mm 90 %"}]
    monkeypatch.setattr(bench_task.registry, "names", lambda kind: ["fake"])
    monkeypatch.setattr(bench_task.registry, "get", lambda kind, name: lambda cfg: list(rows))
    monkeypatch.setenv("PICO_LAB_CPU_FLAGS", "avx avx2 fma")
    cfg = OmegaConf.create(
        {"bench": {"suites": []}, "paths": {"output_dir": str(tmp_path)}, "trainer": {"precision": "32"}}
    )
    bench_task.bench(cfg)
    machine = json.loads((tmp_path / "bench.json").read_text())["machine"]
    assert machine["precision"] == "fp32" and machine["cpu_flags"] == ["avx", "avx2", "fma"]
    markdown = (tmp_path / "bench.md").read_text()
    assert "- fake: slow row: aten::mm 90 %" in markdown
    assert "top_ops" not in markdown.split("\n\n")[1].splitlines()[0]  # a list under the table, not a column


@pytest.mark.slow
def test_the_suite_on_a_tiny_pico_counts_the_uncached_step_with_its_encoder(tmp_path, monkeypatch) -> None:
    """The whole suite on PiCo at 28 px, batches of 2: the uncached step's counted call (which fills the feature
    cache for the cached step) counts what a plain uncached step counts; the cached step counts less (no encoder)."""
    from pico_lab import configs
    from pico_lab.bench import roofline_suite
    from pico_lab.bench.training_suite import _batches, _for_training

    tiny = ["data.batch_size=2", "data.eval_batch_size=2", "model.input_size=28"]
    compose = configs.compose_config
    monkeypatch.setattr(configs, "compose_config", lambda overrides=(), **kw: compose([*overrides, *tiny], **kw))
    cfg = compose(["task=bench", f"paths.output_dir={tmp_path}", "precision=fp32", "bench.roofline.models=[pico]",
                   "bench.repeats=2", "bench.min_repeats=1"])
    rows = {r["name"].split(", of the")[0]: r for r in roofline_suite.roofline(cfg)}
    uncached = rows["pico: training step, uncached features (2 images, 28 px)"]
    cached = rows["pico: training step, cached features (2 images, 28 px)"]
    assert 0 < cached["gflop"] < uncached["gflop"] and 0 < uncached["value"] <= 1 and 0 < cached["value"] <= 1
    assert rows["pico: test batch (2 images, 28 px)"]["gflop"] > 0

    from pico_lab.bench.inference_suite import _model

    model = _model(cfg, ["model=pico"])
    optimizer, batch = _for_training(model), _batches(1, 2, 28)[0]
    model.use_feature_cache = False

    def plain_uncached_step() -> None:
        loss = sum(model.compute_losses(batch, 0).values())
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()

    assert round(roofline_suite.count_flops(plain_uncached_step) / 1e9, 2) == uncached["gflop"]
