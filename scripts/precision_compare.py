"""fp32 against bf16 for one job: does PiCo at fp32 give the bf16 reference result within the seed spread?

    python scripts/precision_compare.py BF16_JOB FP32_JOB LONG_CSV METHOD OUT_DIR

BF16_JOB and FP32_JOB are two finished job dirs of the same config and seed but for
``model.backbone.precision`` / ``trainer.precision``; LONG_CSV is a sweep's ``*_long.csv`` (method, seed, class,
metric, value) holding METHOD's bf16 jobs over several seeds, the yardstick: the per-class and class-mean
standard deviation over those seeds. Writes ``compare.md`` and ``compare.json`` into OUT_DIR.

The rule, fixed before the fp32 job finished: fp32 counts as interchangeable with bf16 for a table when, on every
class-mean metric, |fp32 − bf16| is inside the 95 % range of the difference of two runs with different seeds,
1.96 · √2 · seed SD (training is chaotic, so a rounding change may act like a new seed, but should not act like
more than one). Within one seed SD is reported beside it as the stricter reading.
"""

from __future__ import annotations

import csv
import json
import statistics
import sys
from collections import defaultdict
from pathlib import Path

METRICS = ("O-AUROC", "I-AUROC", "AUPRO")
MEAN = "mean"
TWO_SEED_RANGE = 1.96 * 2**0.5  # 95 % range of the difference of two independent seeds, in seed SDs


def per_class(job: Path) -> dict[str, dict[str, float]]:
    """{class: {metric: value in %}} from a job's metrics_per_class.csv, plus the class mean."""
    with (job / "metrics_per_class.csv").open() as f:
        rows = {row["class"]: {m: 100 * float(row[m]) for m in METRICS} for row in csv.DictReader(f)}
    rows = {name: values for name, values in rows.items() if name != MEAN}
    rows[MEAN] = {m: statistics.fmean(v[m] for v in rows.values()) for m in METRICS}
    return rows


def final_val_loss(job: Path) -> float:
    """The last ``val/loss`` logged in a job's logs/metrics.csv (the end-of-training validation)."""
    with (job / "logs" / "metrics.csv").open() as f:
        losses = [float(row["val/loss"]) for row in csv.DictReader(f) if row.get("val/loss")]
    return losses[-1]


def seed_spread(long_csv: Path, method: str) -> tuple[list[int], dict[str, dict[str, float]]]:
    """The seeds of METHOD in a long table and the standard deviation over them, per class and of the class mean."""
    values: dict[tuple[str, str], dict[int, float]] = defaultdict(dict)
    with long_csv.open() as f:
        for row in csv.DictReader(f):
            if row["method"] == method and row["metric"] in METRICS:
                values[(row["class"], row["metric"])][int(row["seed"])] = 100 * float(row["value"])
    seeds = sorted({s for v in values.values() for s in v})
    classes = sorted({c for c, _ in values})
    spread = {c: {m: statistics.stdev(values[(c, m)].values()) for m in METRICS} for c in classes}
    means = {m: [statistics.fmean(values[(c, m)][s] for c in classes) for s in seeds] for m in METRICS}
    spread[MEAN] = {m: statistics.stdev(means[m]) for m in METRICS}
    return seeds, spread


def main(bf16_job: str, fp32_job: str, long_csv: str, method: str, out_dir: str) -> None:
    bf16, fp32 = per_class(Path(bf16_job)), per_class(Path(fp32_job))
    seeds, spread = seed_spread(Path(long_csv), method)
    result = {
        name: {
            m: {
                "bf16": bf16[name][m],
                "fp32": fp32[name][m],
                "fp32_minus_bf16": fp32[name][m] - bf16[name][m],
                "seed_sd": spread[name][m],
            }
            for m in METRICS
        }
        for name in bf16
    }
    lines = [
        f"| class | {' | '.join(f'{m} bf16 / fp32 (Δ; seed SD)' for m in METRICS)} |",
        "|---|" + "---|" * len(METRICS),
    ]
    for name, values in result.items():
        cells = [
            f"{v['bf16']:.1f} / {v['fp32']:.1f} ({v['fp32_minus_bf16']:+.1f}; {v['seed_sd']:.1f})"
            for v in values.values()
        ]
        lines.append(f"| {'**class mean**' if name == MEAN else name} | {' | '.join(cells)} |")
    mean = result[MEAN]
    within = all(abs(v["fp32_minus_bf16"]) <= v["seed_sd"] for v in mean.values())
    interchangeable = all(abs(v["fp32_minus_bf16"]) <= TWO_SEED_RANGE * v["seed_sd"] for v in mean.values())
    losses = {"bf16": final_val_loss(Path(bf16_job)), "fp32": final_val_loss(Path(fp32_job))}
    losses["relative_difference"] = losses["fp32"] / losses["bf16"] - 1
    ranges = ", ".join(f"{m} {TWO_SEED_RANGE * v['seed_sd']:.1f}" for m, v in mean.items())
    lines += [
        "",
        f"bf16 job: `{bf16_job}`; fp32 job: `{fp32_job}`; seed SD: standard deviation over {method}'s bf16 seeds "
        f"{seeds} in `{long_csv}`.",
        f"Class-mean |Δ| inside the two-seed 95 % range (1.96 · √2 · seed SD = "
        f"{ranges}) on every metric, "
        f"so fp32 interchangeable with bf16: **{'yes' if interchangeable else 'no'}**.",
        f"Class-mean |Δ| within one seed SD on every metric (stricter): **{'yes' if within else 'no'}**.",
        f"Validation loss at the end of training: bf16 {losses['bf16']:.5f}, fp32 {losses['fp32']:.5f} "
        f"({100 * losses['relative_difference']:+.2f} %).",
    ]
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    (out / "compare.md").write_text("\n".join(lines) + "\n")
    (out / "compare.json").write_text(
        json.dumps(
            {
                "seeds": seeds,
                "interchangeable": interchangeable,
                "within_one_seed_sd": within,
                "val_loss": losses,
                "per_class": result,
            },
            indent=2,
        )
        + "\n"
    )
    print("\n".join(lines))


if __name__ == "__main__":
    if len(sys.argv) != 6:
        sys.exit(__doc__)
    main(*sys.argv[1:])
