"""The plugin-author guide (docs/plugins.md), executed as written: a separate package installed with pip (offline),
found through its entry point, its configs on the search path without ``hydra.searchpath``."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import REPO

FILE_BLOCK = re.compile(r"<!-- file: (?P<path>[^ ]+) -->\n```\w*\n(?P<body>.*?)```", re.S)


def _install_readme_plugin(source: Path, site: Path) -> None:
    """Write the guide's file blocks into ``source`` and pip-install them into ``site`` (no index, no network)."""
    blocks = FILE_BLOCK.findall((REPO / "docs" / "plugins.md").read_text())
    assert {rel for rel, _ in blocks} >= {"pyproject.toml", "pico_lab_gamma/__init__.py", "pico_lab_gamma/gamma.py",
                                          "pico_lab_gamma/conf/stage/photometric/gamma.yaml"}
    for rel, body in blocks:
        (source / rel).parent.mkdir(parents=True, exist_ok=True)
        (source / rel).write_text(body)
    install = subprocess.run(
        [sys.executable, "-m", "pip", "install", "-q", "--no-index", "--no-build-isolation", "--no-deps",
         "--target", str(site), str(source)],
        capture_output=True, text=True, timeout=300,
    )
    assert install.returncode == 0, install.stdout[-2000:] + install.stderr[-2000:]
    assert (site / "pico_lab_gamma" / "conf" / "stage" / "photometric" / "gamma.yaml").is_file(), "YAML installed"


@pytest.mark.slow
def test_external_plugin_is_installed_discovered_listed_and_runs(cli, tmp_path):
    site = tmp_path / "site"
    _install_readme_plugin(tmp_path / "src", site)
    env = {"PYTHONPATH": str(site)}

    listing = cli("task=list", f"paths.root_dir={tmp_path}", env=env)
    assert listing.returncode == 0, listing.stderr[-3000:]
    line = next(row for row in listing.stdout.splitlines() if " gamma " in row)
    assert line.split()[:2] == ["stage", "gamma"] and "stage/photometric/gamma.yaml" in line
    assert "Warning" not in listing.stderr or "__init__" not in listing.stderr

    run = cli(
        "+experiment=smoke",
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
