"""The method-comparison table in the paper's Table 1 layout (a Hydra ``on_multirun_end`` callback).

Rows: one per class, then "Average" (the class mean), its interval over seeds, the runs, each seed's
class mean ("seed 0 (class mean)"), then one per defect type where the jobs report ``per_defect_type``
("defect: crack", mean over seeds); columns: one per
method with "O-AUROC/I-AUROC/AUPRO" in percent (mean over seeds), then "Improvement (vs Dinomaly)":
target method minus reference method, in points, per metric. Written as ``<name>.md``, ``.csv``
and ``.tex`` (booktabs) in the sweep dir, plus ``<name>_long.csv`` with every job's per-class
value (method, seed, class, metric, value) for re-analysis. ``claims`` (``reports/claims.py``) adds
``<name>_claims.{md,csv,tex}``: each paper claim's paired per-seed differences, interval and verdict.

Jobs are grouped by method (the job's Hydra choice of ``method_group``, default the ``model``
config group) and seed. A unified run has every class in one job; class-separated runs (one job
per class, e.g. a sweep over ``data.categories``) are merged per (method, seed). The class mean of
a seed averages the classes where the metric is defined; the "interval" row is the half-width of
the two-sided 95 % Student-t interval of the seed class-means (``interval="t95"``) or their sample
standard deviation (``interval="std"``); with one seed it is "n/a". A failed job is counted in the
``runs`` row and never silently dropped; a method whose jobs all failed shows "failed".

``block`` reads one metrics block of every job instead of its top level (``in_distribution``, ``shifted``,
``per_illumination.I04``: the illumination-shift blocks of :mod:`pico_lab.evaluation.evaluate`); a finished
job without it is one line. ``rows="illuminations"`` lays the table out by light instead: one row per
light of the jobs' ``per_illumination`` blocks ("I04 (held out)"), each cell the mean over seeds of the
class mean, then the runs; ``<name>_long.csv`` then has an ``illumination`` column. Claims read their own
blocks (``claims.py``; a claim without one reads the table's).
"""

from __future__ import annotations

import dataclasses
import logging
from collections import defaultdict
from collections.abc import Callable, Collection
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from hydra.experimental.callback import Callback
from omegaconf import DictConfig

from pico_lab.errors import ConfigError
from pico_lab.reports.claims import Claim, check_claim, claims_frame, within_seed_difference
from pico_lab.reports.sweep import JobRecord, read_sweep
from pico_lab.reports.tables import interval_half_width, write_table

log = logging.getLogger(__name__)

INTERVALS = ("t95", "std")
ROWS = ("classes", "illuminations")
#: How a light's row names its role in the jobs' illumination split.
ROLES = {"train": "train", "heldout": "held out"}
DEFAULT_LABELS = {
    "patchcore": "PatchCore", "dinomaly": "Dinomaly", "rdpp": "RD++", "msflow": "MSFlow", "inpformer": "INP-Former",
    "pico": "PiCo",
}


class Comparison:
    """Per (method, seed) per-class metrics of a sweep, merged over class-separated jobs; ``block``: the
    metrics block read (None: the top level of ``metrics.json``)."""

    def __init__(
        self, records: list[JobRecord], metrics: list[str], method_group: str = "model", block: str | None = None
    ) -> None:
        self.metrics = list(metrics)
        self.values: dict[str, dict[Any, dict[str, dict[str, float | None]]]] = defaultdict(lambda: defaultdict(dict))
        self.type_values: dict[str, dict[Any, dict[str, dict[str, float | None]]]] = defaultdict(
            lambda: defaultdict(dict)
        )  # method -> seed -> defect type -> metric -> value (data sets that record defect types)
        self.runs: dict[str, list[int]] = defaultdict(lambda: [0, 0])  # method -> [ok, total]
        for record in records:
            method = record.choice(method_group)
            self.runs[method][1] += 1
            if not record.ok:
                continue
            self.runs[method][0] += 1
            source = record.block(block)
            if source is None:
                known = [k for k, v in record.metrics.items() if isinstance(v, dict) and "per_class" in v] + [
                    f"per_illumination.{light}" for light in record.metrics.get("per_illumination") or {}
                ]
                raise ConfigError(
                    f"comparison table block={block!r}: {record.directory / 'metrics.json'} has no such block "
                    f"(its blocks: {known or 'none'}; a job evaluated without an illumination split has none)"
                )
            per_class = source.get("per_class") or {}
            seed = record.value("seed", 0)
            for category, values in per_class.items():
                self.values[method][seed][category] = {m: values.get(m) for m in self.metrics}
            for kind, values in (source.get("per_defect_type") or {}).items():
                self.type_values[method][seed][kind] = {m: values.get(m) for m in self.metrics}

    @property
    def methods(self) -> list[str]:
        return list(self.runs)

    def classes(self) -> list[str]:
        return sorted({c for seeds in self.values.values() for classes in seeds.values() for c in classes})

    def defect_types(self) -> list[str]:
        return sorted({k for seeds in self.type_values.values() for kinds in seeds.values() for k in kinds})

    def class_value(
        self, method: str, category: str, metric: str, by_type: bool = False, seeds: Collection | None = None
    ) -> float | None:
        """Mean over seeds (all, or those in ``seeds``) of one class's (or, ``by_type``, defect type's) metric;
        None when no such seed defines it."""
        source = self.type_values if by_type else self.values
        values = [
            classes[category][metric]
            for seed, classes in source.get(method, {}).items()
            if (seeds is None or seed in seeds) and category in classes and classes[category].get(metric) is not None
        ]
        return float(np.mean(values)) if values else None

    def seed_class_means(self, method: str, metric: str) -> dict[Any, float]:
        """Seed -> that seed's class mean of ``metric`` (classes where it is defined), in seed order."""
        means = {}
        for seed, classes in sorted(self.values.get(method, {}).items()):
            defined = [v[metric] for v in classes.values() if v.get(metric) is not None]
            if defined:
                means[seed] = float(np.mean(defined))
        return means

    def seeds(self) -> list:
        return sorted({seed for seeds in self.values.values() for seed in seeds})

    def long_frame(self) -> pd.DataFrame:
        rows = [
            {"method": method, "seed": seed, "class": category, "metric": metric, "value": value}
            for method, seeds in self.values.items()
            for seed, classes in seeds.items()
            for category, values in classes.items()
            for metric, value in values.items()
        ]
        return pd.DataFrame(rows, columns=["method", "seed", "class", "metric", "value"])


def _diff(a: list[float | None], b: list[float | None]) -> list[float | None]:
    """Element-wise a - b; None where either is undefined."""
    return [None if x is None or y is None else x - y for x, y in zip(a, b)]


def paired_difference(target: dict, reference: dict, seeds: Collection | None = None) -> float | None:
    """Mean over the seeds both have (and in ``seeds``) of target − reference (seed -> class mean each)."""
    both = sorted(set(target) & set(reference) & (set(seeds) if seeds is not None else set(target)))
    return float(np.mean([target[seed] - reference[seed] for seed in both])) if both else None


def _cell(values: list[float | None], digits: int, signed: bool = False) -> str:
    fmt = f"{{:+.{digits}f}}" if signed else f"{{:.{digits}f}}"
    return ("/" if not signed else " / ").join("n/a" if v is None else fmt.format(100 * v) for v in values)


def comparison_frame(
    comparison: Comparison,
    method_order: list[str] | None = None,
    labels: dict[str, str] | None = None,
    reference: str | None = "dinomaly",
    target: str | None = "pico",
    interval: str = "t95",
    digits: int = 1,
) -> pd.DataFrame:
    """The Table 1 frame: class rows + Average + interval + runs; one column per method (+ improvement)."""
    if interval not in INTERVALS:
        raise ValueError(f"comparison table interval={interval!r}; expected one of {list(INTERVALS)}")
    labels = {**DEFAULT_LABELS, **(labels or {})}
    present = comparison.methods
    order = [m for m in (method_order or []) if m in present] + [m for m in present if m not in (method_order or [])]
    metrics = comparison.metrics
    improve = reference in present and target in present and reference != target
    header = "/".join(metrics)
    columns = ["Category"] + [f"{labels.get(m, m)} ({header})" for m in order]
    if improve:
        columns.append(f"Improvement ({labels.get(target, target)} vs {labels.get(reference, reference)})")
    # The improvement pairs seeds: over the seeds both methods ran, so a sweep still under way (the
    # reference at seed 0, the target at seeds 0-2) does not set one seed against the mean of three.
    paired = set(comparison.values.get(target, {})) & set(comparison.values.get(reference, {})) if improve else set()

    def value_rows(names: list[str], by_type: bool) -> list[list[str]]:
        rows = []
        for name in names:
            row = [f"defect: {name}" if by_type else name]
            values = {method: [comparison.class_value(method, name, m, by_type) for m in metrics] for method in order}
            for method in order:
                row.append(_cell(values[method], digits) if comparison.runs[method][0] > 0 else "failed")
            if improve:
                at = {method: [comparison.class_value(method, name, m, by_type, paired) for m in metrics]
                      for method in (target, reference)}
                row.append(_cell(_diff(at[target], at[reference]), digits, signed=True))
            rows.append(row)
        return rows

    rows = value_rows(comparison.classes(), by_type=False)
    average, spread, runs = (
        ["Average"],
        [f"± ({'95 % t-interval' if interval == 't95' else 'std'} over seeds)"],
        ["runs"],
    )
    # Seed -> class mean, per method and metric: behind the Average, the interval, the per-seed rows.
    per_seed = {method: [comparison.seed_class_means(method, m) for m in metrics] for method in order}
    means: dict[str, list[float | None]] = {}
    for method in order:
        seed_values = [list(s.values()) for s in per_seed[method]]
        means[method] = [float(np.mean(v)) if v else None for v in seed_values]
        ok, total = comparison.runs[method]
        average.append(_cell(means[method], digits) if ok else "failed")
        widths = [interval_half_width(v, interval) for v in seed_values]
        spread.append("/".join("n/a" if w is None else f"±{100 * w:.{digits}f}" for w in widths))
        runs.append(f"{ok}/{total}")
    if improve:
        differences = [paired_difference(t, r, paired) for t, r in zip(per_seed[target], per_seed[reference])]
        average.append(_cell(differences, digits, signed=True))
        spread.append("")
        runs.append("")
    rows += [average, spread, runs]
    # Each seed's class mean (the values behind the interval and the paired differences of the claims).
    for seed in comparison.seeds():
        row = [f"seed {seed} (class mean)"]
        at_seed = {method: [s.get(seed) for s in per_seed[method]] for method in order}
        for method in order:
            values = at_seed[method]
            row.append(_cell(values, digits) if any(v is not None for v in values) else "—")
        if improve:
            row.append(_cell(_diff(at_seed[target], at_seed[reference]), digits, signed=True))
        rows.append(row)
    # Per defect type (where the data set records types): NG objects of the type vs the Good objects of
    # the classes it occurs in, pooled over those classes; mean over seeds.
    rows += value_rows(comparison.defect_types(), by_type=True)
    return pd.DataFrame(rows, columns=columns)


def illumination_roles(records: list[JobRecord]) -> dict[str, str]:
    """Light -> its role in the finished jobs' illumination splits ("train", "held out"; both where jobs differ),
    for every light of their ``per_illumination`` blocks, sorted."""
    roles: dict[str, set[str]] = defaultdict(set)
    for record in records:
        if not record.ok:
            continue
        split = record.metrics.get("illumination_split") or {}
        for light in record.metrics.get("per_illumination") or {}:
            roles[light] |= {ROLES[part] for part in ROLES if light in split.get(part, [])} or {"neither"}
    return {light: "/".join(sorted(roles[light])) for light in sorted(roles)}


def illumination_frame(
    by_light: dict[str, Comparison],
    roles: dict[str, str],
    method_order: list[str] | None = None,
    labels: dict[str, str] | None = None,
    reference: str | None = "dinomaly",
    target: str | None = "pico",
    digits: int = 1,
) -> pd.DataFrame:
    """One row per light ("I04 (held out)"): per method the mean over seeds of the class mean of each metric
    under that light alone (+ the paired improvement of ``target`` over ``reference``), then the runs."""
    labels = {**DEFAULT_LABELS, **(labels or {})}
    first = next(iter(by_light.values()))
    present = first.methods
    order = [m for m in (method_order or []) if m in present] + [m for m in present if m not in (method_order or [])]
    metrics = first.metrics
    improve = reference in present and target in present and reference != target
    columns = ["Illumination"] + [f"{labels.get(m, m)} ({'/'.join(metrics)})" for m in order]
    if improve:
        columns.append(f"Improvement ({labels.get(target, target)} vs {labels.get(reference, reference)})")
    rows = []
    for light, comparison in by_light.items():
        per_seed = {method: [comparison.seed_class_means(method, m) for m in metrics] for method in order}
        row = [f"{light} ({roles[light]})"]
        for method in order:
            means = [float(np.mean(list(s.values()))) if s else None for s in per_seed[method]]
            row.append(_cell(means, digits) if comparison.runs[method][0] else "failed")
        if improve:
            differences = [paired_difference(t, r) for t, r in zip(per_seed[target], per_seed[reference])]
            row.append(_cell(differences, digits, signed=True))
        rows.append(row)
    runs = ["runs"] + [f"{first.runs[m][0]}/{first.runs[m][1]}" for m in order] + ([""] if improve else [])
    return pd.DataFrame([*rows, runs], columns=columns)


class ComparisonTable(Callback):
    """Writes ``<name>.{md,csv,tex}``, ``<name>_long.csv``, ``sweep_summary.md`` and, with ``claims``,
    ``<name>_claims.{md,csv,tex}`` (each claim's paired per-seed differences and verdict, ``claims.py``)."""

    def __init__(
        self,
        name: str = "baselines",
        metrics: list[str] | None = None,
        method_group: str = "model",
        method_order: list[str] | None = None,
        labels: dict[str, str] | None = None,
        reference: str | None = "dinomaly",
        target: str | None = "pico",
        interval: str = "t95",
        digits: int = 1,
        caption: str = "",
        claims: list[dict] | None = None,
        block: str | None = None,
        rows: str = "classes",
    ) -> None:
        if interval not in INTERVALS:
            raise ValueError(f"ComparisonTable interval={interval!r}; expected one of {list(INTERVALS)}")
        if rows not in ROWS:
            raise ConfigError(f"ComparisonTable rows={rows!r}; expected one of {list(ROWS)}")
        if rows == "illuminations" and block:
            raise ConfigError(f"ComparisonTable rows=illuminations reads the per_illumination blocks; block={block!r} "
                              "must be null")
        self.name, self.method_group, self.caption = name, method_group, caption
        self.block, self.rows = block, rows
        self.claims = []
        for i, spec in enumerate(claims or []):
            try:
                claim = Claim(**dict(spec))
            except TypeError as error:
                raise ValueError(
                    f"ComparisonTable claims[{i}]={dict(spec)}: expected keys target, reference and optionally "
                    f"metric, margin, source, block, minus_block ({error})"
                ) from None
            self.claims.append(claim if claim.block else dataclasses.replace(claim, block=block))
        self.metrics = list(metrics or ["O-AUROC", "I-AUROC", "AUPRO"])
        self.method_order = list(method_order or ["dinomaly", "rdpp", "msflow", "inpformer", "pico"])
        self.labels = dict(labels or {})
        self.reference, self.target, self.interval, self.digits = reference, target, interval, digits

    def build(self, sweep_dir: Path) -> list[Path]:
        records = read_sweep(sweep_dir)
        if not records:
            raise FileNotFoundError(f"{sweep_dir}: no job dirs with .hydra/config.yaml — nothing to tabulate")
        comparisons: dict[str | None, Comparison] = {}

        def comparison(block: str | None) -> Comparison:
            if block not in comparisons:
                comparisons[block] = Comparison(records, self.metrics, self.method_group, block)
            return comparisons[block]

        long_path = Path(sweep_dir) / f"{self.name}_long.csv"
        if self.rows == "illuminations":
            roles = illumination_roles(records)
            if not roles:
                raise ConfigError(f"ComparisonTable {self.name} rows=illuminations: no finished job in {sweep_dir} "
                                  "has per_illumination blocks (jobs evaluated without an illumination split)")
            by_light = {light: comparison(f"per_illumination.{light}") for light in roles}
            frame = illumination_frame(
                by_light, roles, self.method_order, self.labels, self.reference, self.target, self.digits
            )
            long = pd.concat([c.long_frame().assign(illumination=light) for light, c in by_light.items()])
        else:
            frame = comparison_frame(
                comparison(self.block), self.method_order, self.labels, self.reference, self.target, self.interval,
                self.digits,
            )
            long = comparison(self.block).long_frame()
        paths = write_table(frame, Path(sweep_dir), self.name, self.caption)
        long.to_csv(long_path, index=False)
        if self.claims:
            checks = [check_claim(c, *self._claim_means(c, comparison)) for c in self.claims]
            labels = {**DEFAULT_LABELS, **self.labels}
            paths += write_table(claims_frame(checks, labels, self.digits), Path(sweep_dir), f"{self.name}_claims",
                                 "The paper's claims on this sweep: paired per-seed differences of class means, "
                                 "their 95 % t-interval, the verdict (pico_lab/reports/claims.py)")
        lines = ["| job | method | status |", "|---|---|---|"]
        lines += [
            f"| {r.directory.name} | {r.choice(self.method_group)} | "
            f"{'ok' if r.ok else 'FAILED: ' + ((r.error or '').strip().splitlines() or [''])[-1][:200]} |"
            for r in records
        ]
        (Path(sweep_dir) / "sweep_summary.md").write_text("\n".join(lines) + "\n")
        return [*paths[:3], long_path, *paths[3:]]

    @staticmethod
    def _claim_means(claim: Claim, comparison: Callable[[str | None], Comparison]) -> tuple[dict, dict]:
        """Seed -> the target's and the reference's class means the claim compares (within-seed differences
        of two blocks for a difference of differences)."""
        means = []
        for method in (claim.target, claim.reference):
            seed_means = comparison(claim.block).seed_class_means(method, claim.metric)
            if claim.minus_block:
                minus = comparison(claim.minus_block).seed_class_means(method, claim.metric)
                seed_means = within_seed_difference(seed_means, minus)
            means.append(seed_means)
        return means[0], means[1]

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        paths = self.build(sweep_dir)
        print(paths[0].read_text())
        log.info("comparison table written to %s", ", ".join(str(p) for p in paths))
