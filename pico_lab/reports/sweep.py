"""Read a sweep directory: one record per job (its overrides, config values, metrics or error)."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf


@dataclass
class JobRecord:
    directory: Path
    config: dict
    metrics: dict | None
    error: str | None = None
    overrides: list[str] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.metrics is not None

    def choice(self, group: str) -> str:
        """The job's choice of config ``group`` (``.hydra/hydra.yaml`` runtime choices, else its overrides)."""
        hydra_file = self.directory / ".hydra" / "hydra.yaml"
        if hydra_file.is_file():
            chosen = OmegaConf.select(OmegaConf.load(hydra_file), f"hydra.runtime.choices.{group}")
            if chosen:
                return str(chosen)
        for override in self.overrides:
            key, _, value = str(override).partition("=")
            if key.lstrip("+~") == group:
                return value
        return "?"

    def block(self, name: str | None) -> dict | None:
        """The metrics block ``name`` of a finished job: None = the top level, else a dotted path such as
        ``shifted`` or ``per_illumination.I04`` (schema: :mod:`pico_lab.evaluation.evaluate`); None where the
        job has no such block."""
        node = self.metrics
        for part in name.split(".") if name else ():
            node = node.get(part) if isinstance(node, dict) else None
        return node if isinstance(node, dict) else None

    def value(self, dotted: str, default=None):
        node = self.config
        for part in dotted.split("."):
            if not isinstance(node, dict) or part not in node:
                return default
            node = node[part]
        return node


def read_sweep(sweep_dir: Path) -> list[JobRecord]:
    """Every job dir under ``sweep_dir`` that holds a ``.hydra/config.yaml``."""
    records = []
    for config_file in sorted(Path(sweep_dir).glob("*/.hydra/config.yaml")):
        job = config_file.parent.parent
        config = OmegaConf.to_container(OmegaConf.load(config_file), resolve=False)
        overrides_file = job / ".hydra" / "overrides.yaml"
        overrides = list(OmegaConf.load(overrides_file)) if overrides_file.is_file() else []
        metrics_file, error_file = job / "metrics.json", job / "error.txt"
        metrics = json.loads(metrics_file.read_text()) if metrics_file.is_file() else None
        error = error_file.read_text().strip() if error_file.is_file() else (None if metrics else "no metrics.json")
        records.append(JobRecord(job, config, metrics, error, overrides))
    return records
