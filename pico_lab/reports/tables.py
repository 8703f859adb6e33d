"""Write one table as Markdown, CSV and LaTeX (booktabs), the format of the paper's tables."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
from scipy import stats


def write_table(frame: pd.DataFrame, directory: Path, name: str, caption: str = "") -> list[Path]:
    """``name.md``, ``name.csv`` and ``name.tex`` in ``directory``; returns the paths."""
    directory.mkdir(parents=True, exist_ok=True)
    paths = [directory / f"{name}.md", directory / f"{name}.csv", directory / f"{name}.tex"]
    markdown = frame.to_markdown(index=False, disable_numparse=True)  # keep '55.0', not 55
    paths[0].write_text((f"{caption}\n\n" if caption else "") + markdown + "\n")
    frame.to_csv(paths[1], index=False)
    latex = frame.style.hide(axis="index").to_latex(hrules=True, column_format="l" + "c" * (frame.shape[1] - 1))
    if caption:
        latex = f"% {caption}\n{latex}"
    paths[2].write_text(latex.replace("±", r"$\pm$").replace("%", r"\%").replace(r"\% ", "% ", 1))
    return paths


def mean_std(values: list[float], scale: float = 100.0, digits: int = 1) -> str:
    """'mean ± std' of a list (std over seeds, ddof=1), scaled to percent; one value has no spread: 'mean'."""
    series = pd.Series(values, dtype=float) * scale
    if len(series) == 1:
        return f"{series.mean():.{digits}f}"
    return f"{series.mean():.{digits}f} ± {series.std(ddof=1):.{digits}f}"


def interval_half_width(values: list[float], kind: str = "t95") -> float | None:
    """95 % Student-t half-width (``t95``) or sample std (``std``) of ``values``; None for fewer than 2."""
    if len(values) < 2:
        return None
    std = float(np.std(values, ddof=1))
    if kind == "std":
        return std
    return float(stats.t.ppf(0.975, len(values) - 1) * std / math.sqrt(len(values)))
