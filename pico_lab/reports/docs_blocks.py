"""The documentation's tables, generated from the committed result files (``outputs/reference/``).

A page marks each generated table with ``<!-- generated: NAME -->`` … ``<!-- /generated -->``; :func:`fill`
re-renders every marked block of a page from the files its renderer reads (Markdown/CSV tables, ``metrics.json``,
``time_v.txt``) and leaves the prose around the blocks as it is. ``python -m pico_lab task=docs`` rewrites the
pages; ``tests/test_docs_blocks.py`` renders them in memory and compares them with the committed pages.
"""

from __future__ import annotations

import csv
import json
import re
from collections.abc import Callable, Iterable
from pathlib import Path

from omegaconf import OmegaConf

from pico_lab.errors import ConfigError
from pico_lab.reports.sweep import read_sweep
from pico_lab.reports.tables import interval_half_width

REFERENCE = Path("outputs/reference")
#: The pages whose tables are all generated (paths relative to the repository root).
PAGE_GLOBS: tuple[str, ...] = ("README.md", "docs/design.md", "docs/performance.md", "docs/results/*.md")
BLOCK = re.compile(r"(<!-- generated: (?P<name>[\w./-]+) -->\n)(?P<body>.*?)(<!-- /generated -->)", re.S)
TABLE_ROW = re.compile(r"^\s*\|.*\|\s*$")
FENCE = re.compile(r"^\s*(```|~~~)")

Renderer = Callable[[Path], str]
BLOCKS: dict[str, Renderer] = {}


def block(name: str) -> Callable[[Renderer], Renderer]:
    """Register a renderer: ``root`` (the repository) -> the Markdown that goes between the block's markers."""

    def add(render: Renderer) -> Renderer:
        BLOCKS[name] = render
        return render

    return add


# ---------------------------------------------------------------- reading and writing tables


def render(header: list[str], rows: Iterable[list[str]]) -> str:
    """A compact Markdown table (``| a | b |``), one line per row, ending in a newline."""
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(str(cell).replace("|", "\\|") for cell in row) + " |" for row in rows]
    return "\n".join(lines) + "\n"


def _file(root: Path, rel: str | Path) -> Path:
    path = root / REFERENCE / rel
    if not path.is_file():
        raise ConfigError(f"{path}: a documentation table reads this file; it is missing")
    return path


def read_csv(root: Path, rel: str | Path) -> list[dict[str, str]]:
    with _file(root, rel).open(newline="") as handle:
        return list(csv.DictReader(handle))


def read_md_tables(root: Path, rel: str | Path) -> list[list[list[str]]]:
    """Every Markdown table of a file, each as rows of stripped cells (header first, separator dropped)."""
    tables: list[list[list[str]]] = []
    current: list[list[str]] = []
    for line in _file(root, rel).read_text().splitlines() + [""]:
        if TABLE_ROW.match(line):
            cells = [cell.strip() for cell in line.strip().strip("|").split("|")]
            if not all(set(cell) <= set(":-") and cell for cell in cells):
                current.append(cells)
        elif current:
            tables.append(current)
            current = []
    return tables


def read_json(root: Path, rel: str | Path) -> dict:
    return json.loads(_file(root, rel).read_text())


def pct(value: float | None, digits: int = 1) -> str:
    return "–" if value is None else f"{100 * value:.{digits}f}"


def copy_csv(
    rel: str,
    columns: list[str] | None = None,
    keep: Callable[[dict], bool] = lambda row: True,
    rename: dict[str, str] | None = None,
) -> Renderer:
    """A renderer that copies selected rows and columns of a committed CSV table."""

    def render_csv(root: Path) -> str:
        rows = [row for row in read_csv(root, rel) if keep(row)]
        if not rows:
            raise ConfigError(f"{root / REFERENCE / rel}: no row of the documentation's selection")
        names = columns or list(rows[0])
        missing = [name for name in names if name not in rows[0]]
        if missing:
            raise ConfigError(f"{root / REFERENCE / rel}: expected column(s) {missing}, found {list(rows[0])}")
        header = [(rename or {}).get(name, name) for name in names]
        return render(header, ([row[name] for name in names] for row in rows))

    return render_csv


def copy_md(
    rel: str, index: int = 0, columns: list[int] | None = None, keep: Callable[[list[str]], bool] = lambda row: True
) -> Renderer:
    """A renderer that copies a Markdown table of a committed file (table ``index``, optional columns)."""

    def render_md(root: Path) -> str:
        tables = read_md_tables(root, rel)
        if index >= len(tables):
            raise ConfigError(f"{root / REFERENCE / rel}: expected at least {index + 1} table(s), found {len(tables)}")
        header, *rows = tables[index]
        picked = columns if columns is not None else list(range(len(header)))
        return render([header[i] for i in picked], ([row[i] for i in picked] for row in rows if keep(row)))

    return render_md


# ---------------------------------------------------------------- README


#: What each config group selects (the options column is read from ``conf/``).
CONFIG_GROUPS: dict[str, str] = {
    "data": "a LightningDataModule (`datamodule` plugins); `data/sim` picks the PiCo-Sim size",
    "model": "a model (`model` plugins) that composes its stages and losses",
    "backbone": "a frozen pretrained encoder, nested: `backbone@model.backbone=…`",
    "stage/photometric": "Stage I (`stage` plugins), nested: `stage/photometric@model.photometric=…`",
    "stage/bottleneck": "Stage II, nested: `stage/bottleneck@model.bottleneck=…`",
    "stage/decoder": "Stage III, nested: `stage/decoder@model.decoder=…`",
    "loss": "one named, weighted loss: `+loss@model.losses.NAME=…`",
    "protocol": "optimiser + schedule (`main` default; `uniform` for every table; `official` per method)",
    "schedule": "replace the protocol's schedule (`+schedule=…`)",
    "precision": "bf16 or fp32 for backbone and trainer (`auto`: bf16 only where native)",
    "trainer": "`lightning.Trainer` arguments",
    "ablation": "the paper's Table 2 variants (`+ablation=…`)",
    "experiment": "one experiment's overrides and sweep (`+experiment=…`)",
    "method": "a model with its ablation variant, one sweep axis (`+method=…`)",
    "policy": "active re-orientation policies",
    "env": "active environments",
    "hparams_search": "Optuna sweeps",
    "logger": "loggers",
    "callbacks": "checkpointing, progress bar, the evaluator",
    "paths": "where data, caches and outputs live",
    "hydra": "run/sweep folder naming; `hydra/launcher` where sweep jobs run",
}


@block("readme/config_groups")
def config_groups(root: Path) -> str:
    conf = root / "conf"
    described = {group.split("/")[0] for group in CONFIG_GROUPS}
    unknown = sorted(p.name for p in conf.iterdir() if p.is_dir() and p.name not in described)
    if unknown:
        raise ConfigError(f"conf/{unknown[0]}: a config group the README does not describe (add it to CONFIG_GROUPS)")
    rows = []
    for group in CONFIG_GROUPS:
        options = sorted(p.stem for p in (conf / group).glob("*.yaml"))
        rows.append([f"`{group}`", CONFIG_GROUPS[group], ", ".join(f"`{o}`" for o in options)])
    return render(["group", "what it selects", "options"], rows)


#: The first run's two machine classes: (row label, committed run folder, link for its row).
FIRST_RUNS: tuple[tuple[str, str], ...] = (
    ("CPU with native bf16 (2026-12-15 host, flags not recorded), 2 cores: bf16", "first_run"),
    ("AMD EPYC with AVX-512-BF16 (no AMX), 2 cores: bf16", "first_run_avx512_bf16"),
    ("CPU without (AVX2 only), 2 cores: fp32", "first_run_avx2"),
)


def _wall_and_rss(text: str) -> tuple[str, str]:
    wall = re.search(r"Elapsed \(wall clock\) time \(h:mm:ss or m:ss\): ([\d:.]+)", text)
    rss = re.search(r"Maximum resident set size \(kbytes\): (\d+)", text)
    if not (wall and rss):
        raise ConfigError("time_v.txt: expected /usr/bin/time -v output (wall clock and maximum resident set size)")
    *hours_minutes, seconds = wall.group(1).split(":")
    minutes = sum(int(v) * 60**i for i, v in enumerate(reversed(hours_minutes)))
    return f"{minutes} min {round(float(seconds))} s", f"{int(rss.group(1)) / 2**20:.2f} GiB"


@block("readme/first_run")
def first_run(root: Path) -> str:
    rows = []
    for label, folder in FIRST_RUNS:
        run = root / REFERENCE / folder
        if (run / "time_v.txt").is_file():
            wall, rss = _wall_and_rss((run / "time_v.txt").read_text())
            rows.append([label, wall, rss, f"[run.md]({REFERENCE / folder / 'run.md'})"])
        else:
            rows.append([label, "being measured", "being measured", "see [docs/performance.md](docs/performance.md)"])
    return render(["machine", "first run (renders the data)", "peak RSS", "record"], rows)


def _mean_and_interval(rows: list[dict[str, str]], column: str) -> tuple[list[str], list[str]]:
    mean = next(r for r in rows if r["Category"] == "Average")[column].split("/")
    spread = next(r for r in rows if r["Category"].startswith("±"))[column].split("/")
    return mean, spread


def _summary(rel: str, label: Callable[[str], str]) -> Renderer:
    """One row per method or variant of a sweep table: class means ± the 95 % t-interval over seeds."""

    def render_summary(root: Path) -> str:
        rows = read_csv(root, rel)
        columns = [c for c in rows[0] if c.endswith("(O-AUROC/I-AUROC/AUPRO)")]
        out = []
        for column in columns:
            mean, spread = _mean_and_interval(rows, column)
            out.append(
                [label(column.removesuffix(" (O-AUROC/I-AUROC/AUPRO)"))]
                + [f"{m} ± {s.lstrip('±')}" for m, s in zip(mean, spread)]
            )
        return render(["", "O-AUROC", "I-AUROC", "AUPRO"], out)

    return render_summary


block("baselines/summary")(_summary("baselines/baselines.csv", lambda name: name))
block("ablation/summary")(_summary("ablation/ablation.csv", lambda name: name))


def _claims(rel: str) -> Renderer:
    """A sweep's claims table with each seed's paired difference."""
    names = ["claim", "source", "paired differences (points)", "mean [95 % t-interval]", "verdict"]

    def render_claims(root: Path) -> str:
        return render(names, ([row[name] for name in names] for row in read_csv(root, rel)))

    return render_claims


block("baselines/claims")(_claims("baselines/baselines_claims.csv"))
block("ablation/claims")(_claims("ablation/ablation_claims.csv"))

# ---------------------------------------------------------------- the comparison and the ablation

block("baselines/per_class")(copy_csv("baselines/baselines.csv"))
block("ablation/per_class")(copy_csv("ablation/ablation.csv"))
block("ablation/precision_check")(copy_md("precision_check/compare.md"))


@block("baselines/patchcore_check")
def patchcore_check(root: Path) -> str:
    """The pre-registered data-set check: PatchCore's per-defect-type O-AUROC over its three comparison seeds."""
    seeds = [
        read_json(root, f"baselines/+experiment=baselines,model=patchcore,seed={s}/metrics.json") for s in (0, 1, 2)
    ]
    rows = []
    for kind, first in seeds[0]["per_defect_type"].items():
        per_seed = [m["per_defect_type"][kind] for m in seeds]
        o_auroc = [m["O-AUROC"] for m in per_seed]
        half = interval_half_width(o_auroc)
        mean = sum(o_auroc) / len(o_auroc)
        rows.append(
            [
                kind,
                str(first["ng_objects"]),
                " ".join(first["classes"]),
                f"{pct(mean)} ± {100 * half:.1f}",
                " / ".join(pct(v) for v in o_auroc),
                f"[{pct(first['O-AUROC_ci_low'])}, {pct(first['O-AUROC_ci_high'])}]",
                *(pct(sum(m[key] for m in per_seed) / len(per_seed)) for key in ("I-AUROC", "AUPRO", "O-AUROC-pooled")),
            ]
        )
    return render(
        [
            "defect type",
            "NG objects",
            "classes",
            "O-AUROC ± 95 % t",
            "per seed",
            "seed 0 bootstrap 95 %",
            "I-AUROC",
            "AUPRO",
            "O-AUROC pooled",
        ],
        rows,
    )


# ---------------------------------------------------------------- active canonicalization

#: The new design's runs (the cell's own lights, pre-scan ceiling) by the loop's detector: what each policy found of
#: what it could find (the full per-policy, per-kind, per-type and per-view tables stay in each run's folder).
CELL_RUNS = {"PatchCore": "cell_patchcore_seed0", "PiCo": "cell_pico_seed0"}


def _sim_arm(row: dict) -> bool:
    return row["Env"] == "sim_arm"


@block("active/summary")
def active_summary(root: Path) -> str:
    """Each detector's run of the new design on the 200 sim-arm hard cases (:data:`CELL_RUNS`): accuracy after
    three moves and what each policy found of what it could find."""
    runs = {name: {r["Policy"]: r for r in read_csv(root, f"active/{run}/active_ceiling.csv") if _sim_arm(r)}
            for name, run in CELL_RUNS.items()}
    policies = list(next(iter(runs.values())))
    header = ["policy (sim arm, 200 hard cases)"]
    for name in runs:
        header += [f"{name}: accuracy after 3 moves, %", f"{name}: found / findable (efficiency, %)"]
    rows = []
    for policy in policies:
        row = [policy]
        for by_policy in runs.values():
            r = by_policy.get(policy)
            row += [r["Acc@3 %"], f"{r['Found / findable']} ({r['Efficiency %']})"] if r else ["–", "–"]
        rows.append(row)
    return render(header, rows)


# ---------------------------------------------------------------- budget, defaults, main jobs


def _learning_curve(model: str) -> Renderer:
    def render_curve(root: Path) -> str:
        rows = read_csv(root, f"learning_curve/+experiment=learning_curve,model={model}/learning_curve.csv")
        out = []
        for i, row in enumerate(rows):
            nxt = rows[i + 1] if i + 1 < len(rows) else None
            gain = f"{100 * (float(nxt['O-AUROC']) - float(row['O-AUROC'])):+.1f}" if nxt else "—"
            out.append(
                [
                    f"{int(row['steps']):,}",
                    *(pct(float(row[k])) for k in ("O-AUROC", "I-AUROC", "AUPRO")),
                    f"{float(row['val_loss']):.4f}",
                    gain,
                ]
            )
        return render(
            ["steps", "O-AUROC", "I-AUROC", "AUPRO", "validation loss", "O-AUROC gain of the next point"], out
        )

    return render_curve


block("learning_curve/dinomaly")(_learning_curve("dinomaly"))
block("learning_curve/pico")(_learning_curve("pico"))
block("main_defaults/grid")(copy_csv("main_defaults/main_defaults.csv"))
block("main_job/pico")(copy_md("main_job/metrics_per_class.md", 0, [0, 1, 2, 7]))
block("main_job/pico_defect_types")(copy_md("main_job/metrics_per_class.md", 1, [0, 1, 2, 3, 4]))
block("main_job/patchcore")(copy_md("patchcore_main/metrics_per_class.md", 0, [0, 1, 2, 7]))
block("main_job/patchcore_defect_types")(copy_md("patchcore_main/metrics_per_class.md", 1, [0, 1, 2, 3, 4]))


# ---------------------------------------------------------------- ours against anomalib


@block("dinomaly_vs_anomalib/swaps")
def dinomaly_swaps(root: Path) -> str:
    """Seed-0 class means of anomalib's and our Dinomaly and of the one-swap-at-a-time runs of ours."""
    runs = [
        ("anomalib 2.7 Dinomaly", "dinomaly_vs_anomalib", "anomalib_dinomaly"),
        ("ours, as in the three-seed table", "dinomaly_vs_anomalib", "dinomaly"),
        ("ours with anomalib's hard-mining ramp", "dinomaly_vs_anomalib_ramp", "dinomaly"),
        ("ours re-run with the official map geometry", "dinomaly_vs_anomalib_geometry", "dinomaly"),
    ]
    rows = []
    for label, folder, method in runs:
        values: dict[tuple[str, str], float] = {}
        for row in read_csv(root, f"{folder}/dinomaly_vs_anomalib_long.csv"):
            if row["method"] == method and row["seed"] == "0":
                values[row["class"], row["metric"]] = float(row["value"])
        classes = sorted({c for c, _ in values})
        means = [pct(sum(values[c, m] for c in classes) / len(classes)) for m in ("O-AUROC", "I-AUROC", "AUPRO")]
        rows.append([label, *means, *(pct(values[c, "AUPRO"]) for c in ("Car", "Holder"))])
    return render(["seed 0, 800 steps", "O-AUROC", "I-AUROC", "AUPRO", "AUPRO Car", "AUPRO Holder"], rows)


block("dinomaly_vs_anomalib/per_class")(copy_csv("dinomaly_vs_anomalib/dinomaly_vs_anomalib.csv"))
block("patchcore_vs_anomalib/per_class")(copy_csv("patchcore_vs_anomalib/patchcore_vs_anomalib.csv"))


# ---------------------------------------------------------------- illumination shift

LIGHT_SHIFT = "light_shift"
#: The metrics of the light-shift tables (class means of each job's metrics.json blocks), in this order.
LIGHT_SHIFT_METRICS = ("O-AUROC", "I-AUROC", "P-AUROC", "AUPRO")
LIGHT_SHIFT_ROLES = {"train": "train", "heldout": "held out"}


def _light_shift_jobs(root: Path) -> tuple[dict[str, dict[int, dict]], dict[str, str]]:
    """(method -> seed -> the job's ``metrics.json``, method -> label) of the sweep's finished jobs, methods in the
    order of ``conf/experiment/light_shift.yaml``; the tables read the jobs, so they do not wait for the grid."""
    sweep = root / REFERENCE / LIGHT_SHIFT
    jobs: dict[str, dict[int, dict]] = {}
    for record in read_sweep(sweep):
        if record.ok:
            jobs.setdefault(record.choice("method"), {})[int(record.value("seed", 0))] = record.metrics
    if not jobs:
        raise ConfigError(f"{sweep}: no finished job (a folder with metrics.json); the light-shift tables read them")
    spec = OmegaConf.load(root / "conf" / "experiment" / f"{LIGHT_SHIFT}.yaml").hydra.callbacks.shifted
    order = [m for m in spec.method_order if m in jobs] + sorted(m for m in jobs if m not in spec.method_order)
    return {m: dict(sorted(jobs[m].items())) for m in order}, {m: str(spec.labels.get(m, m)) for m in order}


def _seeds(seeds: dict) -> str:
    return f"{len(seeds)} ({', '.join(map(str, seeds))})"


def _block_means(seeds: dict[int, dict], path: str) -> list[float | None]:
    """Per metric, the mean over seeds of the class mean in the metrics block at dotted ``path``."""
    out = []
    for metric in LIGHT_SHIFT_METRICS:
        values = []
        for metrics in seeds.values():
            node = metrics
            for part in path.split("."):
                node = node.get(part, {})
            if node.get("mean", {}).get(metric) is not None:
                values.append(node["mean"][metric])
        out.append(sum(values) / len(values) if values else None)
    return out


def _slash(values: list[float | None], signed: bool = False) -> str:
    return "/".join("–" if v is None else (f"{100 * v:+.1f}" if signed else pct(v)) for v in values)


def _split_of(jobs: dict[str, dict[int, dict]]) -> dict[str, list[str]]:
    return next(iter(next(iter(jobs.values())).values()))["illumination_split"]


def _method_columns(jobs: dict[str, dict[int, dict]], labels: dict[str, str]) -> list[str]:
    """One header per method: its label and the seeds behind the means (cells: LIGHT_SHIFT_METRICS in %)."""
    return [f"{labels[m]}, seed{'s' * (len(s) > 1)} {', '.join(map(str, s))}" for m, s in jobs.items()]


@block("light_shift/conditions")
def light_shift_conditions(root: Path) -> str:
    """Per method (a column): the in-distribution and the shifted block, mean over the finished seeds, and the
    difference in points."""
    jobs, labels = _light_shift_jobs(root)
    split = _split_of(jobs)
    ids = [_block_means(seeds, "in_distribution") for seeds in jobs.values()]
    shifted = [_block_means(seeds, "shifted") for seeds in jobs.values()]
    drop = [[None if a is None or b is None else b - a for a, b in zip(i, s)] for i, s in zip(ids, shifted)]
    rows = [[f"in distribution ({', '.join(split['train'])})", *map(_slash, ids)],
            [f"shifted ({', '.join(split['heldout'])})", *map(_slash, shifted)],
            ["difference (points)", *(_slash(d, signed=True) for d in drop)]]
    return render(["block", *_method_columns(jobs, labels)], rows)


@block("light_shift/per_illumination")
def light_shift_per_illumination(root: Path) -> str:
    """One row per light: per method the class means under that light alone, mean over the finished seeds."""
    jobs, labels = _light_shift_jobs(root)
    split = _split_of(jobs)
    role = {light: LIGHT_SHIFT_ROLES[part] for part in LIGHT_SHIFT_ROLES for light in split[part]}
    lights = sorted({light for seeds in jobs.values() for m in seeds.values() for light in m["per_illumination"]})
    rows = [[f"{light} ({role.get(light, 'neither')})",
             *(_slash(_block_means(seeds, f"per_illumination.{light}")) for seeds in jobs.values())]
            for light in lights]
    return render(["light", *_method_columns(jobs, labels)], rows)


@block("light_shift/claims")
def light_shift_claims(root: Path) -> str:
    """The grid's claims (``light_shift_claims.csv``, rebuilt at the end of each invocation): the claim's name (its
    source up to the first space: C1 … C4, defined on the page), mean and verdict."""
    rows = read_csv(root, f"{LIGHT_SHIFT}/light_shift_claims.csv")
    return render(["claim", "mean [95 % t]", "verdict"],
                  ([row["source"].split(" ")[0], row["mean [95 % t-interval]"], row["verdict"]] for row in rows))


def _range(values: list[float], scale: float = 1.0, digits: int = 1) -> str:
    """``low–high`` over classes (one value: just it)."""
    low, high = f"{scale * min(values):.{digits}f}", f"{scale * max(values):.{digits}f}"
    return low if low == high else f"{low}–{high}"


def _map_region_files(root: Path) -> dict[str, dict[int, list[dict[str, str]]]]:
    """Method -> seed -> the rows of the finished light-shift jobs' ``map_regions.csv``."""
    sweep = root / REFERENCE / LIGHT_SHIFT
    files: dict[str, dict[int, list[dict[str, str]]]] = {}
    for record in read_sweep(sweep):
        path = record.directory / "map_regions.csv"
        if record.ok and path.is_file():
            seed = int(record.value("seed", 0))
            files.setdefault(record.choice("method"), {})[seed] = read_csv(root, path.relative_to(root / REFERENCE))
    if not files:
        raise ConfigError(f"{sweep}: no finished job has map_regions.csv (task=report run=JOB writes it)")
    return {m: dict(sorted(seeds.items())) for m, seeds in files.items()}


def _class_means(seeds: dict[int, list[dict[str, str]]], lights: tuple[str, ...], column: str) -> dict[str, float]:
    """Class -> the mean over seeds and ``lights`` of ``column`` of the NG-image rows under them (empty cells left
    out)."""
    values: dict[str, list[float]] = {}
    for table in seeds.values():
        for r in table:
            if r["illumination"] in lights and r["images"] == "anomalous" and r[column] != "":
                values.setdefault(r["category"], []).append(float(r[column]))
    return {c: sum(v) / len(v) for c, v in sorted(values.items())}


#: The map-regions columns of the docs: header -> (map_regions.csv column, scale, digits).
MAP_REGION_COLUMNS = {
    "dark %": ("share_dark", 100, 1), "map: defect": ("map_defect", 1, 2), "map: dark": ("map_dark", 1, 2),
    "> defect mean %": ("above_defect", 100, 1),
}


@block("light_shift/map_regions")
def light_shift_map_regions(root: Path) -> str:
    """Per method, NG images, from the finished jobs' ``map_regions.csv`` (pico_lab/reports/map_regions.py): the
    range over classes (each averaged over the seeds) of each column, the training lights pooled in one row (their
    mean per class), each held-out light in a row of its own."""
    jobs, labels = _light_shift_jobs(root)
    files = _map_region_files(root)
    rows = []
    for method in [m for m in jobs if m in files]:
        lights = sorted({(r["illumination"], r["role"]) for table in files[method].values() for r in table})
        train = tuple(light for light, role in lights if role == "train")
        groups = ([(train, "train")] if train else []) + [((light,), role) for light, role in lights if role != "train"]
        for group, role in groups:
            cells = [_class_means(files[method], group, column) for column, _, _ in MAP_REGION_COLUMNS.values()]
            rows.append([labels[method], f"{', '.join(group)} ({role})", *(
                _range(list(c.values()), scale, digits) if c else "–"
                for c, (_, scale, digits) in zip(cells, MAP_REGION_COLUMNS.values()))])
    return render(["method", "light", *MAP_REGION_COLUMNS], rows)


def _map_regions_per_class(light: str) -> Renderer:
    def render_per_class(root: Path) -> str:
        """Per class under ``light`` (NG images, mean over seeds): each method's mean map over defect and dark
        pixels and its P-AUROC under that light (``per_illumination`` block)."""
        jobs, labels = _light_shift_jobs(root)
        files = _map_region_files(root)
        methods = [m for m in jobs if m in files]
        cells = {m: (_class_means(files[m], (light,), "map_defect"), _class_means(files[m], (light,), "map_dark"))
                 for m in methods}
        p_auroc = {m: {} for m in methods}
        for m in methods:
            for seed in files[m]:
                for c, v in jobs[m].get(seed, {}).get("per_illumination", {}).get(light, {}).get(
                        "per_class", {}).items():
                    if v.get("P-AUROC") is not None:
                        p_auroc[m].setdefault(c, []).append(v["P-AUROC"])
        classes = sorted({c for m in methods for c in cells[m][0]})

        def cell(m: str, c: str) -> str:
            defect, dark, p = cells[m][0].get(c), cells[m][1].get(c), p_auroc[m].get(c)
            text = ["–" if v is None else f"{v:.2f}" for v in (defect, dark)]
            return " / ".join([*text, pct(sum(p) / len(p)) if p else "–"])

        return render([f"{light} class", *(f"{labels[m]}: map defect / dark, P-AUROC" for m in methods)],
                      ([c, *(cell(m, c) for m in methods)] for c in classes))

    return render_per_class


for _light in ("I04", "I07"):  # the held-out lights of conf/experiment/light_shift.yaml
    block(f"light_shift/map_regions/{_light}")(_map_regions_per_class(_light))


# ---------------------------------------------------------------- performance

BENCH_LATEST = ("full_2026-12-15b", "full_2026-12-24")
BENCH_MEASUREMENTS: tuple[tuple[str, str], ...] = (
    ("inference", "encoder full forward (12 blocks), 224 px"),
    ("inference", "pico pipeline, 224 px"),
    ("inference", "pico / encoder"),
    ("inference", "dinomaly / encoder"),
    ("inference", "dinomaly pipeline / anomalib 2.7.0 Dinomaly"),
    ("inference", "pico (LA3) at 448 px (1024 tokens)"),
    ("inference", "softmax decoder at 448 px (1024 tokens)"),
    ("training", "pico: no cache"),
    ("training", "pico: cache, later epochs"),
    ("training", "pico: bottleneck + decoder alone"),
    ("training", "Dinomaly vs anomalib 2.7: ours, no cache / anomalib"),
    ("training", "Dinomaly vs anomalib 2.7: ours, cache / anomalib"),
    (
        "training_scale",
        "pico (LA3, linear attention): training time per sample 448 px / 224 px (4× tokens), "
        "bottleneck + decoder alone",
    ),
    (
        "training_scale",
        "pico with softmax-attention decoder: training time per sample 448 px / 224 px (4× tokens), "
        "bottleneck + decoder alone",
    ),
    ("memory", "peak RSS, default config"),  # a prefix: runs differ in steps (the row's name says how many)
    ("patchcore", "fit: anomalib time / ours"),
    ("patchcore", "inference: ours / anomalib img/s"),
    ("metrics", "AUPRO exact (float32) time, best of 3"),
    ("metrics", "AUPRO legacy time / exact time (float32)"),
    ("data", "render + PNG write (steady)"),
    ("data", "read: decode + resize 256->224, 2 workers"),
    ("active", "sim_arm: seconds per case (reset + 4 views + 3 moves)"),
)


def bench_values(root: Path, run: str) -> dict[tuple[str, str], tuple[str, str]]:
    """(suite, name) -> (value, unit) of a committed ``bench.md``; the first row wins where a name repeats."""
    header, *rows = read_md_tables(root, f"bench/{run}/bench.md")[0]
    at = {name: i for i, name in enumerate(header)}
    values: dict[tuple[str, str], tuple[str, str]] = {}
    for row in rows:
        values.setdefault((row[at["suite"]], row[at["name"]]), (row[at["value"]], row[at["unit"]]))
    return values


def bench_value(values: dict[tuple[str, str], tuple[str, str]], key: tuple[str, str]) -> tuple[str, str] | None:
    """The row ``key`` names: the same name, else the first whose name begins with it and a comma."""
    if key in values:
        return values[key]
    suite, name = key
    return next((v for (s, n), v in values.items() if s == suite and n.startswith(f"{name}, ")), None)


@block("performance/latest")
def performance_latest(root: Path) -> str:
    runs = {run: bench_values(root, run) for run in BENCH_LATEST}
    rows = []
    for key in BENCH_MEASUREMENTS:
        found = [bench_value(runs[run], key) for run in BENCH_LATEST]
        units = [f[1] for f in found if f is not None]
        rows.append([key[0], key[1], units[0] if units else "", *(f[0] if f else "–" for f in found)])
    return render(["suite", "measurement", "unit", *(f"`{run}`" for run in BENCH_LATEST)], rows)


# ---------------------------------------------------------------- pages


def pages(root: Path) -> list[Path]:
    """The documentation pages whose tables are generated, in a fixed order."""
    found = {p for pattern in PAGE_GLOBS for p in root.glob(pattern) if p.is_file()}
    return sorted(found)


def fill(text: str, root: Path, page: str = "page") -> str:
    """``text`` with every marked block re-rendered from the committed files under ``root``."""

    def replace(match: re.Match) -> str:
        name = match["name"]
        if name not in BLOCKS:
            raise ConfigError(f"{page}: unknown generated block {name!r}; known: {', '.join(sorted(BLOCKS))}")
        return match.group(1) + BLOCKS[name](root) + match.group(4)

    return BLOCK.sub(replace, text)


def typed_tables(text: str) -> list[int]:
    """Line numbers (1-based) of Markdown table rows outside generated blocks and code fences."""
    inside_block = inside_fence = False
    found = []
    for number, line in enumerate(text.splitlines(), 1):
        if FENCE.match(line):
            inside_fence = not inside_fence
        elif line.startswith("<!-- generated: "):
            inside_block = True
        elif line.startswith("<!-- /generated -->"):
            inside_block = False
        elif TABLE_ROW.match(line) and not (inside_block or inside_fence):
            found.append(number)
    return found


def write_pages(root: Path) -> list[Path]:
    """Re-render every page's blocks in place; returns the pages that changed."""
    changed = []
    for path in pages(root):
        text = path.read_text()
        new = fill(text, root, str(path.relative_to(root)))
        if new != text:
            path.write_text(new)
            changed.append(path)
    return changed
