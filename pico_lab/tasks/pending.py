"""Tasks that later issues build: each says so in one line instead of crashing."""

from __future__ import annotations

from omegaconf import DictConfig

from pico_lab.registry import register

PENDING: dict[str, str] = {}


def _pending(name: str, what: str):
    def task(cfg: DictConfig) -> None:
        print(f"task={name} ({what}) is not built yet in this version of PiCo-Lab.")

    task.__name__ = task.__qualname__ = f"pending_{name}"
    task.writes_outputs = False
    return task


for _name, _what in PENDING.items():
    register("task", _name)(_pending(_name, _what))
