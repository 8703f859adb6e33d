"""Folders that sit below others never import them, at the top of a module or inside a function.

``sim`` renders the data set that ``data`` reads, so ``data`` may import ``sim`` and not the reverse (both write
files through :mod:`pico_lab.atomic_files`); ``reports`` draws from what ``evaluation`` wrote, so ``evaluation``
never imports ``reports`` (the task adds :class:`~pico_lab.reports.run_figures.RunFigures`).
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[1] / "pico_lab"
#: (folder, folder it must not import)
BELOW = [("sim", "data"), ("evaluation", "reports"), ("metrics", "evaluation")]


def imported_modules(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{alias.name}" for alias in node.names)  # from pico_lab import data
    return names


@pytest.mark.parametrize("lower, upper", BELOW)
def test_lower_folder_never_imports_the_upper(lower, upper):
    offending = sorted(
        f"{path.relative_to(PACKAGE.parent)} imports {name}"
        for path in (PACKAGE / lower).rglob("*.py")
        for name in imported_modules(path)
        if name == f"pico_lab.{upper}" or name.startswith(f"pico_lab.{upper}.")
    )
    assert not offending, "\n".join(offending)
