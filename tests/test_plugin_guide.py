"""The README's plugin-author guide, executed: an external package found through its entry point."""

from __future__ import annotations

import json
import re
from pathlib import Path

from conftest import REPO

FILE_BLOCK = re.compile(r"<!-- file: (?P<path>[^ ]+) -->\n```\w*\n(?P<body>.*?)```", re.S)


def _install_readme_plugin(root: Path) -> None:
    """Write the README's file blocks and a dist-info with the entry point (what pip would make)."""
    blocks = FILE_BLOCK.findall((REPO / "README.md").read_text())
    assert len(blocks) >= 3, "README plugin guide lost its file blocks"
    for rel, body in blocks:
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_text(body)
    entry = re.search(r'\[project.entry-points."pico_lab.plugins"\]\n(\w+) = "(\w+)"', (REPO / "README.md").read_text())
    assert entry, "README lost the entry-point declaration"
    dist = root / "pico_lab_gamma-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: pico-lab-gamma\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[pico_lab.plugins]\n{entry.group(1)} = {entry.group(2)}\n")


def test_external_plugin_is_discovered_listed_and_runs(cli, tmp_path):
    pkg_root = tmp_path / "site"
    _install_readme_plugin(pkg_root)
    env = {"PYTHONPATH": str(pkg_root)}
    search = "hydra.searchpath=[pkg://pico_lab_gamma.conf]"

    listing = cli("task=list", search, f"paths.root_dir={tmp_path}", env=env)
    assert listing.returncode == 0, listing.stderr[-3000:]
    line = next(row for row in listing.stdout.splitlines() if " gamma " in row)
    assert line.split()[:2] == ["stage", "gamma"] and "stage/photometric/gamma.yaml" in line

    run = cli(
        "+experiment=smoke",
        search,
        "stage/photometric@model.photometric=gamma",
        "model.photometric.gamma=0.6",
        f"paths.root_dir={tmp_path}",
        env=env,
    )
    assert run.returncode == 0, run.stderr[-3000:]
    (config,) = (tmp_path / "outputs").rglob("metrics.json")
    resolved = (config.parent / ".hydra" / "config.yaml").read_text()
    assert "pico_lab_gamma.gamma.GammaStage" in resolved and "gamma: 0.6" in resolved
    assert json.loads(config.read_text())["per_class"]
