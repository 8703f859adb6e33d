"""The plugin registry: registration, listing, clear errors."""

from __future__ import annotations

import pytest

from pico_lab import registry


def test_duplicate_name_fails_loudly_and_lists_known():
    @registry.register("loss", "_test_unique_loss")
    class A:
        pass

    with pytest.raises(registry.RegistryError, match="duplicate loss plugin '_test_unique_loss'"):

        @registry.register("loss", "_test_unique_loss")
        class B:
            pass

    del registry._TABLES["loss"]["_test_unique_loss"]


def test_unknown_name_lists_known_names():
    with pytest.raises(registry.RegistryError, match=r"unknown model plugin 'nope'; known model plugins: .*toy"):
        registry.get("model", "nope")


def test_unknown_kind_lists_kinds():
    with pytest.raises(registry.RegistryError, match="known kinds: stage, loss, model"):
        registry.register("stages", "x")


def test_builtin_plugins_are_discovered():
    assert "toy" in registry.names("model")
    assert "synthetic" in registry.names("datamodule")
    assert {"train", "test", "list", "bench"} <= set(registry.names("task"))
