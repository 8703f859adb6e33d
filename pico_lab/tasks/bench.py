"""``task=bench``: run registered benchmark suites, print and save JSON + Markdown."""

from __future__ import annotations

import json
import platform
import time

import torch
from omegaconf import DictConfig

from pico_lab import registry
from pico_lab.bench import run_precision
from pico_lab.hardware import choose_precision, cpu_flags, cpu_has_native_bf16
from pico_lab.tasks.common import ConfigError, output_dir

#: A row's column that is a list, not a cell: written under the table of bench.md (the roofline's profiles).
TOP_OPS = "top_ops"


def machine_description(cfg: DictConfig | None = None) -> dict:
    """The host and the run's resolved precision: what every row of bench.json was measured on."""
    precision = run_precision(cfg) if cfg is not None else choose_precision("auto")[0]
    return {
        "platform": platform.platform(),
        "processor": platform.processor() or platform.machine(),
        "cpu_threads": torch.get_num_threads(),
        "cpu_capability": torch.backends.cpu.get_cpu_capability(),  # AVX2 | AVX512 | ...
        "native_bf16": cpu_has_native_bf16(),  # False: every bf16 row of this run is emulated (slow)
        "precision": precision,  # the run's, resolved (precision=auto: bf16 only where native); every suite's
        "cpu_flags": sorted(cpu_flags()),  # /proc/cpuinfo: what the roofline's FLOP/cycle is derived from
        "torch": torch.__version__,
        "python": platform.python_version(),
    }


def rows_to_markdown(rows: list[dict]) -> str:
    columns: list[str] = []
    for row in rows:
        columns += [c for c in row if c not in columns and c != TOP_OPS]
    lines = ["| " + " | ".join(columns) + " |", "|" + "---|" * len(columns)]
    lines += ["| " + " | ".join(str(row.get(c, "")) for c in columns) + " |" for row in rows]
    profiled = [row for row in rows if row.get(TOP_OPS)]
    if profiled:
        lines += ["", "Top operators by self CPU time (torch.profiler, one call) of the rows below the roofline's bar:"]
        lines += [f"- {row['suite']}: {row['name']}: {row[TOP_OPS]}" for row in profiled]
    return "\n".join(lines)


@registry.register("task", "bench")
def bench(cfg: DictConfig) -> list[dict]:
    """Run ``bench.suites`` (all registered suites when empty)."""
    known = registry.names("bench")
    wanted = list(cfg.bench.suites) or known
    unknown = [s for s in wanted if s not in known]
    if unknown:
        raise ConfigError(f"bench.suites: unknown suite(s) {unknown}; known suites: {', '.join(known)}")
    rows: list[dict] = []
    seconds: dict[str, float] = {}  # each suite's wall time: what a whole run's time is made of
    for name in wanted:
        start = time.perf_counter()
        rows += registry.get("bench", name)(cfg)
        seconds[name] = round(time.perf_counter() - start, 1)
        print(f"suite {name}: {seconds[name]:.1f} s")
    rows += [{"suite": "bench", "name": f"suite {n}: wall time", "value": s, "unit": "s"} for n, s in seconds.items()]
    rows.append(
        {
            "suite": "bench",
            "name": "every suite above: wall time",
            "value": round(sum(seconds.values()), 1),
            "unit": "s",
        }
    )
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    result = {"machine": machine_description(cfg), "rows": rows}
    (out / "bench.json").write_text(json.dumps(result, indent=2))
    markdown = rows_to_markdown(rows)
    (out / "bench.md").write_text(f"Machine: {result['machine']}\n\n{markdown}\n")
    print(markdown)
    return rows
