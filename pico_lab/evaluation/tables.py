"""Per-class metric tables (CSV with raw values, Markdown in percent) written with pandas."""

from __future__ import annotations

from pathlib import Path

import pandas as pd

CSV_NAME, MARKDOWN_NAME = "metrics_per_class.csv", "metrics_per_class.md"
NOT_PERCENT = ("threshold",)
COUNTS = ("ng_objects", "good_objects")


def metrics_frame(metrics: dict) -> pd.DataFrame:
    """One row per class plus a ``mean`` row; one column per metric (CI bounds included)."""
    rows = {**metrics["per_class"], "mean": metrics["mean"]}
    frame = pd.DataFrame.from_dict(rows, orient="index")
    frame.index.name = "class"
    return frame


def markdown_table(frame: pd.DataFrame, decimals: int = 1) -> str:
    """Values in percent; a bootstrapped metric shows its interval as ``value [low, high]``."""
    shown = pd.DataFrame(index=frame.index)
    for column in frame.columns:
        if column.endswith(("_ci_low", "_ci_high")):
            continue
        scale = 1.0 if column in NOT_PERCENT else 100.0

        def fmt(value, scale=scale, column=column) -> str:
            if isinstance(value, str):
                return value
            if column in COUNTS and not pd.isna(value):
                return str(int(value))
            return "–" if pd.isna(value) else f"{value * scale:.{decimals}f}"

        cells = frame[column].map(fmt)
        low, high = f"{column}_ci_low", f"{column}_ci_high"
        if low in frame.columns:
            bounds = frame[low].map(fmt) + ", " + frame[high].map(fmt)
            cells = cells + " [" + bounds + "]"
            cells[frame[low].isna()] = frame[column].map(fmt)[frame[low].isna()]
        shown[column] = cells
    return shown.to_markdown(disable_numparse=True)


def write_tables(metrics: dict, directory: str | Path) -> tuple[Path, Path]:
    """Write ``metrics_per_class.csv`` (raw values) and ``metrics_per_class.md`` (percent)."""
    directory = Path(directory)
    frame = metrics_frame(metrics)
    csv_path, md_path = directory / CSV_NAME, directory / MARKDOWN_NAME
    frame.to_csv(csv_path)
    note = "Values in %; brackets: 95 % bootstrap interval (objects for O-AUROC, views for I-AUROC)."
    text = f"{note}\n\n{markdown_table(frame)}\n"
    if metrics.get("per_defect_type"):
        text += (
            "\nPer defect type: a type's NG objects against the Good test objects of the same class, averaged over the "
            "classes it occurs in (weighted by its NG objects); O-AUROC-pooled ranks all those classes together."
            f"\n\n{markdown_table(defect_type_frame(metrics['per_defect_type']))}\n"
        )
    md_path.write_text(text)
    return csv_path, md_path


def defect_type_frame(per_type: dict) -> pd.DataFrame:
    """One row per defect type: its metrics (intervals included), then its object counts and classes."""
    frame = pd.DataFrame.from_dict(per_type, orient="index")
    frame.index.name = "defect type"
    if "classes" in frame.columns:
        frame["classes"] = frame["classes"].map(lambda c: " ".join(c) if isinstance(c, list) else c)
    return frame
