"""``metrics.json``'s ``provenance`` block: what made a result (command, code, machine, precision, versions, times)."""

from __future__ import annotations

import json
import shlex
import subprocess
from datetime import datetime
from pathlib import Path

import pytest

from pico_lab.provenance import RELEVANT_CPU_FLAGS, code_version, machine, machine_line


def _git(repo: Path, *args: str) -> str:
    done = subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@example.org", *args], cwd=repo,
                          capture_output=True, text=True, check=True)
    return done.stdout.strip()


def test_code_version_of_a_checkout_and_outside_one(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / "pkg").mkdir(parents=True)
    (repo / "pkg" / "__init__.py").write_text("")
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "commit", "-q", "-m", "first")
    head = _git(repo, "rev-parse", "HEAD")
    assert code_version(repo / "pkg") == {"commit": head, "dirty": False}
    (repo / "outputs").mkdir()
    (repo / "outputs" / "metrics.json").write_text("{}")  # run outputs are not code
    assert code_version(repo / "pkg") == {"commit": head, "dirty": False}
    (repo / "pkg" / "__init__.py").write_text("x = 1\n")
    assert code_version(repo / "pkg") == {"commit": head, "dirty": True}

    unknown = {"commit": None, "dirty": None}
    (tmp_path / "plain").mkdir()
    (tmp_path / "plain" / "__init__.py").write_text("")
    assert code_version(tmp_path / "plain") == unknown  # not a git checkout
    (repo / "venv" / "site" / "pkg").mkdir(parents=True)  # an installed copy inside some other checkout
    (repo / "venv" / "site" / "pkg" / "__init__.py").write_text("")
    assert code_version(repo / "venv" / "site" / "pkg") == unknown
    monkeypatch.setenv("PATH", str(tmp_path / "no-git-here"))
    assert code_version(repo / "pkg") == unknown  # no git at all: still no error


def test_the_code_recorded_is_the_checkouts_state_when_the_run_began(monkeypatch):
    """A file edited while a long job runs is not the code that job imported: ``collect`` reports the commit and
    dirty flag read when the run's clock was made, not those at its end."""
    from omegaconf import OmegaConf

    import pico_lab.provenance as provenance

    states = iter([{"commit": "a" * 40, "dirty": False}, {"commit": "b" * 40, "dirty": True}])
    monkeypatch.setattr(provenance, "code_version", lambda *args: next(states))
    clock = provenance.PhaseClock()
    assert provenance.code_version() == {"commit": "b" * 40, "dirty": True}  # the checkout changed meanwhile
    block = provenance.collect(OmegaConf.create({"model": {}}), None, clock)
    assert block["code"] == {"commit": "a" * 40, "dirty": False}


def test_cpu_flags_come_from_the_host_or_the_environment(monkeypatch):
    monkeypatch.setenv("PICO_LAB_CPU_FLAGS", "avx2, amx_bf16 sse4_2")
    found = machine()
    assert found["cpu_flags"] == {flag: flag in ("avx2", "amx_bf16") for flag in RELEVANT_CPU_FLAGS}
    assert isinstance(found["cpu"], str) and found["cores"] >= found["usable_cores"] >= 1
    line = machine_line()
    assert "CPU flags amx_bf16 avx2 (not avx512_bf16 avx512f fma)" in line and "cores usable" in line
    assert found["allocator"] in ("glibc", "system") and line.endswith(f"; malloc {found['allocator']}")


@pytest.mark.slow
def test_a_run_records_its_provenance_and_report_keeps_it(cli, tmp_path):
    overrides = ["+experiment=smoke", "experiment_name=with space", "estimate=true", f"paths.root_dir={tmp_path}"]
    done = cli(*overrides, env={"PICO_LAB_CPU_FLAGS": "avx512f fma"})
    assert done.returncode == 0, done.stderr[-3000:]
    (run,) = (tmp_path / "outputs" / "runs").rglob("metrics.json")
    run = run.parent
    metrics = json.loads((run / "metrics.json").read_text())
    block = metrics["provenance"]

    assert shlex.split(block["command"]) == ["python", "-m", "pico_lab", *overrides]
    assert isinstance(block["code"]["commit"], str) and isinstance(block["code"]["dirty"], bool)  # this checkout
    assert block["machine"]["cpu_flags"] == {f: f in ("avx512f", "fma") for f in RELEVANT_CPU_FLAGS}
    assert block["machine"]["gpu"] is None or isinstance(block["machine"]["gpu"]["capability"], str)
    # python -m pico_lab starts again under tcmalloc where the loader finds it (pico_lab/memory.py)
    from pico_lab.memory import TCMALLOC_LIBRARY, find_library

    tcmalloc = find_library("tcmalloc_minimal") == TCMALLOC_LIBRARY
    assert block["machine"]["allocator"] == ("tcmalloc" if tcmalloc else "glibc")
    assert block["precision"] == {"backbone": None, "trainer": "32-true"}  # the toy model has no backbone
    assert set(block["versions"]) == {"python", "torch", "lightning"}
    started, ended = (datetime.fromisoformat(block[k].replace("Z", "+00:00")) for k in ("started_utc", "ended_utc"))
    assert started <= ended and block["wall_seconds"] > 0
    assert set(block["phase_seconds"]) == {"estimate", "train", "validation", "test"}  # no rendering, no Stage I
    assert all(isinstance(v, float) and v >= 0 for v in block["phase_seconds"].values())
    assert set(block["estimate_seconds"]) == {"train", "validation", "test"}
    assert block["peak_rss"]["self_mib"] > 0 and block["peak_rss"]["render_workers_mib"] is None
    assert "machine: " in (run / "__main__.log").read_text()

    meta = json.loads((run / "predictions" / "meta.json").read_text())
    assert meta["provenance"] == block
    original = (run / "metrics.json").read_text()
    rebuilt = cli("task=report", f"run={run}", f"paths.root_dir={tmp_path}")
    assert rebuilt.returncode == 0, rebuilt.stderr[-3000:]
    assert (run / "metrics.json").read_text() == original
