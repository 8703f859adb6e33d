"""README.md and docs/: every table is generated from the committed result files (``task=docs``), none is typed."""

from __future__ import annotations

import re
import shutil

import pytest
from conftest import REPO

from pico_lab import registry
from pico_lab.errors import ConfigError
from pico_lab.reports import docs_blocks

PAGES = docs_blocks.pages(REPO)
LINK = re.compile(r"\]\((?P<target>[^)\s]+)\)|<img src=\"(?P<img>[^\"]+)\"")


def _name(page) -> str:
    return str(page.relative_to(REPO))


def test_the_generated_pages_exist():
    names = {_name(p) for p in PAGES}
    assert {
        "README.md",
        "docs/design.md",
        "docs/performance.md",
        "docs/results/baselines.md",
        "docs/results/ablation.md",
        "docs/results/active.md",
    } <= names


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_every_block_equals_its_rendering_from_the_committed_files(page):
    text = page.read_text()
    assert docs_blocks.fill(text, REPO, _name(page)) == text, f"{_name(page)}: run `python -m pico_lab task=docs`"


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_no_markdown_table_outside_a_generated_block(page):
    lines = docs_blocks.typed_tables(page.read_text())
    assert not lines, f"{_name(page)}: typed table rows at lines {lines}; put the table in a generated block"


@pytest.mark.parametrize("page", PAGES, ids=_name)
def test_every_relative_link_and_figure_exists(page):
    for match in LINK.finditer(page.read_text()):
        target = (match["target"] or match["img"]).split("#")[0]
        if not target or "://" in target or target.startswith("mailto:"):
            continue
        assert (page.parent / target).exists(), f"{_name(page)}: link to {target}, which does not exist"


def test_sizes_a_newcomer_can_read():
    docs = [p for p in (REPO / "docs").rglob("*.md")]
    assert len((REPO / "README.md").read_text()) <= 15_000
    for page in docs:
        assert len(page.read_text()) <= 20_000, _name(page)
    assert len((REPO / "README.md").read_text()) + sum(len(p.read_text()) for p in docs) <= 75_000


def test_an_edited_cell_in_a_copy_of_a_page_fails_the_check(tmp_path):
    copy = tmp_path / "README.md"
    shutil.copy(REPO / "README.md", copy)
    text = copy.read_text()
    start = text.index("<!-- generated: baselines/summary -->")
    row = text.index("| PiCo |", start)
    cell = text.index(" | ", row + 2) + 3
    edited = text[:cell] + "9" + text[cell + 1 :]
    copy.write_text(edited)
    assert docs_blocks.fill(copy.read_text(), REPO) != copy.read_text()
    assert docs_blocks.fill(copy.read_text(), REPO) == text  # task=docs restores it


def test_a_typed_table_and_an_unknown_block_are_caught():
    typed = "prose\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\n```\n| in a code fence |\n```\n"
    assert docs_blocks.typed_tables(typed) == [3, 4, 5]
    with pytest.raises(ConfigError, match="unknown generated block 'nope'"):
        docs_blocks.fill("<!-- generated: nope -->\n<!-- /generated -->\n", REPO)


def test_task_docs_rewrites_the_blocks_of_a_checkout_from_its_result_files(tmp_path):
    (tmp_path / "outputs").symlink_to(REPO / "outputs")
    (tmp_path / "conf").symlink_to(REPO / "conf")
    page = tmp_path / "README.md"
    page.write_text("Intro.\n\n<!-- generated: baselines/summary -->\n| stale |\n<!-- /generated -->\n\nAfter.\n")
    assert docs_blocks.write_pages(tmp_path) == [page]
    text = page.read_text()
    assert (
        text.startswith("Intro.\n\n<!-- generated: baselines/summary -->\n|  | O-AUROC |") and "| stale |" not in text
    )
    assert text.endswith("<!-- /generated -->\n\nAfter.\n") and docs_blocks.write_pages(tmp_path) == []
    assert registry.get("task", "docs").writes_outputs is False


def test_a_missing_result_file_is_one_line_naming_it(tmp_path):
    with pytest.raises(ConfigError, match="baselines.csv: a documentation table reads this file; it is missing"):
        docs_blocks.BLOCKS["baselines/summary"](tmp_path)
