"""``task=docs``: rewrite the generated tables of README.md and docs/ from the committed result files."""

from __future__ import annotations

from omegaconf import DictConfig

from pico_lab import CONF_DIR
from pico_lab.registry import register
from pico_lab.reports.docs_blocks import pages, write_pages


@register("task", "docs")
def docs(cfg: DictConfig) -> list[str]:
    """Re-render every ``<!-- generated: NAME -->`` block of the checkout's pages (the folder above ``conf/``)."""
    root = CONF_DIR.parent
    changed = write_pages(root)
    print(f"docs: {len(changed)} of {len(pages(root))} page(s) rewritten" + "".join(f"\n  {p}" for p in changed))
    return [str(p) for p in changed]


docs.writes_outputs = False  # it writes the checkout's pages, not a run dir of its own
