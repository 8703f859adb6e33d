"""A CPU run that asks for bf16 on a CPU without native bf16 is told so, with the overrides that fix it."""

from __future__ import annotations

import logging

import pytest

from pico_lab import hardware
from pico_lab.configs import compose_config


@pytest.fixture
def emulated_bf16(monkeypatch):
    monkeypatch.setattr(hardware, "cpu_has_native_bf16", lambda: False)


def test_default_config_on_a_cpu_without_native_bf16_warns_with_the_fix(emulated_bf16, caplog):
    cfg = compose_config([])
    with caplog.at_level(logging.WARNING, logger=hardware.__name__):
        assert hardware.warn_if_bf16_is_emulated(cfg)
    (record,) = caplog.records
    assert "model.backbone.precision, trainer.precision ask for bf16" in record.getMessage()
    fix = record.getMessage().split("For speed add: ")[1].split(" (")[0].split()
    assert fix == ["model.backbone.precision=fp32", "trainer.precision=32"]
    fixed = compose_config(fix)  # the overrides it names compose and leave no bf16 key
    assert hardware.bf16_keys(fixed) == [] and not hardware.warn_if_bf16_is_emulated(fixed)


@pytest.mark.parametrize(
    "overrides",
    [
        ["model.backbone.precision=fp32", "trainer.precision=32"],  # nothing asks for bf16
        ["trainer.accelerator=gpu"],  # not a CPU run
    ],
)
def test_no_warning_without_bf16_on_the_cpu(emulated_bf16, overrides, caplog):
    with caplog.at_level(logging.WARNING, logger=hardware.__name__):
        assert not hardware.warn_if_bf16_is_emulated(compose_config(overrides))
    assert not caplog.records


def test_no_warning_where_bf16_is_native(monkeypatch, caplog):
    monkeypatch.setattr(hardware, "cpu_has_native_bf16", lambda: True)
    with caplog.at_level(logging.WARNING, logger=hardware.__name__):
        assert not hardware.warn_if_bf16_is_emulated(compose_config([]))
    assert not caplog.records


def test_bf16_keys_finds_nested_precision_keys_only():
    cfg = compose_config(["model.backbone.precision=bf16", "trainer.precision=32", "+extra.name=bf16_notes"])
    assert hardware.bf16_keys(cfg) == ["model.backbone.precision"]
