"""A Hydra callback that turns a finished sweep into the paper-style table (one command, one table).

``on_multirun_end`` reads every job's ``metrics.json`` and resolved config, groups jobs by
``row_key`` (e.g. ``ablation_variant`` or ``model_name``), and writes ``<name>.md``, ``.csv``
and ``.tex`` into the sweep dir with mean ± std over the remaining sweep axes (seeds). A job
that failed appears as ``failed`` in its cells and is counted, never silently dropped.
"""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Any

import pandas as pd
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from pico_lab.reports.sweep import JobRecord, read_sweep
from pico_lab.reports.tables import mean_std, write_table

log = logging.getLogger(__name__)


def metric_value(metrics: dict, name: str):
    """A class-mean test metric (``O-AUROC``) or a dotted path into ``metrics.json`` (``validation.loss``)."""
    if name in metrics.get("mean", {}):
        return metrics["mean"][name]
    node = metrics
    for part in name.split("."):
        node = node.get(part) if isinstance(node, dict) else None
    return node


def summary_frame(
    records: list[JobRecord],
    row_key: str,
    metrics: list[str],
    row_order: list[str] | None = None,
    labels: dict[str, str] | None = None,
) -> pd.DataFrame:
    """One row per ``row_key`` value: mean ± std over its jobs of each metric's class mean.

    ``row_key``: a dotted config key, or ``overrides`` (the job's sweep overrides, e.g. one row per grid point).
    """
    groups: dict[str, list[JobRecord]] = {}
    for record in records:
        key = (",".join(o for o in record.overrides if not o.startswith("+experiment=")) if row_key == "overrides"
               else str(record.value(row_key, "?")))
        groups.setdefault(key, []).append(record)
    order = [r for r in (row_order or []) if r in groups] + sorted(set(groups) - set(row_order or []))
    rows = []
    for key in order:
        jobs = groups[key]
        done = [j for j in jobs if j.ok]
        row: dict[str, Any] = {"variant": (labels or {}).get(key, key)}
        for metric in metrics:
            values = [metric_value(j.metrics, metric) for j in done]
            values = [v for v in values if v is not None]
            # class-mean test metrics in %; other values of metrics.json (validation.loss) as they are
            percent = any(metric in j.metrics.get("mean", {}) for j in done)
            formatted = mean_std(values) if percent else mean_std(values, scale=1.0, digits=4)
            row[metric] = formatted if values else "failed" if not done else "n/a"
        row["runs"] = f"{len(done)}/{len(jobs)}" + (" (failed: see sweep_summary.md)" if len(done) < len(jobs) else "")
        rows.append(row)
    return pd.DataFrame(rows)


class SweepTable(Callback):
    """Writes ``<name>.{md,csv,tex}`` and ``sweep_summary.md`` in the sweep dir after a multirun."""

    def __init__(
        self,
        name: str,
        row_key: str,
        metrics: list[str] | None = None,
        row_order: list[str] | None = None,
        labels: dict[str, str] | None = None,
        caption: str = "",
    ) -> None:
        self.name, self.row_key, self.caption = name, row_key, caption
        self.metrics = list(metrics or ["O-AUROC", "I-AUROC", "AUPRO"])
        self.row_order, self.labels = list(row_order or []), dict(labels or {})

    def build(self, sweep_dir: Path) -> list[Path]:
        records = read_sweep(sweep_dir)
        if not records:
            raise FileNotFoundError(f"{sweep_dir}: no job dirs with .hydra/config.yaml — nothing to tabulate")
        frame = summary_frame(records, self.row_key, self.metrics, self.row_order, self.labels)
        paths = write_table(frame, sweep_dir, self.name, self.caption)
        lines = ["| job | status |", "|---|---|"]
        lines += [
            f"| {r.directory.name} | {'ok' if r.ok else 'FAILED: ' + (r.error or '').splitlines()[-1][:200]} |"
            for r in records
        ]
        (sweep_dir / "sweep_summary.md").write_text("\n".join(lines) + "\n")
        return paths

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        paths = self.build(sweep_dir)
        print(paths[0].read_text())
        print(f"sweep table written to {', '.join(str(p) for p in paths)}")
        failed = [r for r in read_sweep(sweep_dir) if not r.ok]
        if failed:
            # The table is written and marks the failed cells; the command still reports failure.
            sys.exit(f"{len(failed)} job(s) failed: see {sweep_dir / 'sweep_summary.md'}")
