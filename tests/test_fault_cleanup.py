"""Faults leave no debris: killed renders take their workers along, data is fsynced before the manifest lists
it, a full disk is one line (and a log line) with no partial file, and tampered predictions are one line."""

from __future__ import annotations

import errno
import json
import logging
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

from pico_lab import atomic_files
from pico_lab.data.errors import DataError
from pico_lab.errors import StorageError
from pico_lab.evaluation import npy_stream
from pico_lab.evaluation.predictions import PredictionWriter
from pico_lab.models.checkpoint_io import atomic_save
from pico_lab.sim.dataset import SimDatasetConfig, generate

REPO = Path(__file__).resolve().parent.parent
FAST_SIM = {"name": "fault", "views": [0], "illuminations": ["I01"], "image_size": 64, "shadow_size": 256}


# --- render workers die with make_data ---------------------------------------------------------------------------

def _stat(pid: int) -> list[str] | None:
    """Fields of /proc/<pid>/stat after the command name (state, ppid, ...), None when the process is gone."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except OSError:
        return None


def _render_workers(parent: int) -> list[int]:
    workers = []
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit() or (fields := _stat(int(entry.name))) is None or int(fields[1]) != parent:
            continue
        try:
            if b"_worker_main" in (entry / "cmdline").read_bytes():
                workers.append(int(entry.name))
        except OSError:
            continue
    return workers


def _running(pid: int) -> bool:
    fields = _stat(pid)
    return fields is not None and fields[0] not in ("Z", "X")  # a zombie renders nothing


@pytest.mark.slow
@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")
def test_killed_make_data_takes_its_render_workers_along(tmp_path):
    args = ["task=make_data", "data=pico_sim", f"data.data_dir={tmp_path}", "data.render_processes=2",
            "data.sim.categories=[Holder,Cube]", "data.sim.good_objects=400", "data.sim.ng_objects=0",
            "data.sim.views=[0]", "data.sim.illuminations=[I01]", "data.sim.image_size=64",
            "data.sim.shadow_size=256", f"hydra.run.dir={tmp_path / 'run'}"]
    proc = subprocess.Popen([sys.executable, "-m", "pico_lab", *args], cwd=REPO, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, env={**os.environ, "MUJOCO_GL": "egl"})
    workers: list[int] = []
    try:
        deadline = time.time() + 120
        while time.time() < deadline:  # both workers started and rendering (an object record is written)
            workers = _render_workers(proc.pid) if len(workers) < 2 else workers
            if len(workers) == 2 and list(tmp_path.glob("pico_sim_*/.progress/*.json")):
                break
            assert proc.poll() is None, "make_data ended before its workers rendered"
            time.sleep(0.05)
        else:
            pytest.fail(f"no two rendering workers within 120 s (found {workers})")
        proc.kill()
        proc.wait()
        deadline = time.time() + 5
        while any(_running(w) for w in workers) and time.time() < deadline:
            time.sleep(0.05)
        assert not [w for w in workers if _running(w)], "render workers outlived the killed make_data"
        assert not list(tmp_path.glob("pico_sim_*/manifest.json")), "the render finished before the kill"
    finally:
        proc.kill()
        for pid in workers:  # without the fix they would render on
            if _running(pid):
                os.kill(pid, signal.SIGKILL)


# --- data fsynced before the manifest --------------------------------------------------------------------------

@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="names file descriptors through /proc")
def test_every_data_file_and_its_directory_is_fsynced_before_the_manifest_is_written(tmp_path, monkeypatch):
    events: list[tuple[str, str]] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append(("fsync", os.readlink(f"/proc/self/fd/{fd}")))
        real_fsync(fd)

    def replace(src, dst) -> None:
        real_replace(src, dst)
        events.append(("replace", str(Path(dst).resolve())))

    monkeypatch.setattr(atomic_files.os, "fsync", fsync)
    monkeypatch.setattr(atomic_files.os, "replace", replace)
    root = (tmp_path / "set").resolve()
    cfg = SimDatasetConfig.from_dict({**FAST_SIM, "categories": ["Cube"], "good_objects": 2, "ng_objects": 0})
    manifest = generate(cfg, root)
    assert len(manifest["files"]) == 2
    manifest_written = events.index(("replace", str(root / "manifest.json")))
    for rel in [*manifest["files"], "_contact_sheets/Cube.png"]:
        final = root / rel
        data = events.index(("fsync", str(final) + atomic_files.TMP_SUFFIX))
        renamed = events.index(("replace", str(final)))
        directory = events.index(("fsync", str(final.parent)), renamed)
        assert data < renamed < directory < manifest_written, rel


# --- disk full: one line, no partial file, a log line ------------------------------------------------------------

def _batch(names: list[str], size: int = 8) -> dict:
    rng = np.random.default_rng(len(names))
    n = len(names)
    return {
        "anomaly_map": torch.from_numpy(rng.random((n, 1, size, size)).astype(np.float32)),
        "mask": torch.zeros(n, 1, size, size),
        "pred_score": torch.from_numpy(rng.random(n)),
        "uncertainty": torch.zeros(n),
        "label": torch.tensor([(i // 2) % 2 for i in range(n)]),  # objects 000, 001 (NG), 002, ... of two images
        "object_label": torch.tensor([(i // 2) % 2 for i in range(n)]),
        "category": ["Ring"] * n,
        "object": [f"{i // 2:03d}" for i in range(n)],
        "view": ["A000"] * n,
        "illumination": ["I01", "I04"] * (n // 2),
        "path": names,
        "mask_path": [""] * n,
    }


def _full_after(calls: int):
    """``NpyStreamWriter.append`` that runs out of space after ``calls`` successful blocks."""
    real, done = npy_stream.NpyStreamWriter.append, []

    def append(self, block) -> None:
        if len(done) >= calls:
            raise OSError(errno.ENOSPC, "No space left on device")
        done.append(1)
        real(self, block)

    return append


def test_disk_full_while_writing_predictions_is_one_logged_line_and_leaves_no_partial_file(
        tmp_path, monkeypatch, caplog):
    monkeypatch.setattr(npy_stream.NpyStreamWriter, "append", _full_after(3))  # the second batch's masks
    out = tmp_path / "predictions"
    predictions = PredictionWriter(out)
    predictions.append(_batch(["a0", "a1", "a2", "a3"]))
    with caplog.at_level(logging.ERROR, logger="pico_lab"), pytest.raises(StorageError) as info:
        predictions.append(_batch(["b0", "b1", "b2", "b3"]))
    message = str(info.value)
    assert message.startswith(f"cannot write {out / 'masks.npy'}: No space left on device (")
    assert "free on its file system" in message and "\n" not in message
    assert not out.exists(), "the partial maps.npy / masks.npy are removed"
    assert message in caplog.text


def test_disk_full_while_saving_a_checkpoint_keeps_the_previous_one_and_is_one_line(tmp_path, monkeypatch):
    path = tmp_path / "checkpoints" / "last.ckpt"
    atomic_save({"w": torch.ones(4)}, path)
    previous = path.read_bytes()
    real_save = torch.save

    class FullDisk:  # a file that takes 1 kB and then fails as a full disk does
        def __init__(self, handle) -> None:
            self.handle, self.size = handle, 0

        def write(self, data) -> int:
            self.size += len(data)
            if self.size > 1024:
                raise OSError(errno.ENOSPC, "No space left on device")
            return self.handle.write(data)

        def __getattr__(self, name):
            return getattr(self.handle, name)

    monkeypatch.setattr(torch, "save", lambda obj, handle: real_save(obj, FullDisk(handle)))
    with pytest.raises(StorageError) as info:
        atomic_save({"w": torch.zeros(100_000)}, path)
    message = str(info.value)
    assert message.startswith(f"cannot write {path}: No space left on device (") and "\n" not in message
    assert "unexpected pos" not in message
    assert path.read_bytes() == previous and sorted(p.name for p in path.parent.iterdir()) == ["last.ckpt"]


_PREDICTIONS_FULL = """
import errno
from pico_lab.evaluation import npy_stream
real = npy_stream.NpyStreamWriter.append
def append(self, block):
    if self.path.name == "masks.npy":
        raise OSError(errno.ENOSPC, "No space left on device")
    real(self, block)
npy_stream.NpyStreamWriter.append = append
"""
_CHECKPOINT_FULL = """
import errno, torch
real = torch.save
class FullDisk:
    def __init__(self, handle):
        self.handle, self.size = handle, 0
    def write(self, data):
        self.size += len(data)
        if self.size > 1024:
            raise OSError(errno.ENOSPC, "No space left on device")
        return self.handle.write(data)
    def __getattr__(self, name):
        return getattr(self.handle, name)
torch.save = lambda obj, handle, *a, **k: real(obj, FullDisk(handle), *a, **k)
"""


@pytest.mark.slow
@pytest.mark.parametrize("fault, victim", [(_PREDICTIONS_FULL, "predictions/masks.npy"),
                                           (_CHECKPOINT_FULL, "checkpoints/last.ckpt")])
def test_disk_full_in_a_run_is_one_error_line_and_in_the_run_log(tmp_path, fault, victim):
    run = tmp_path / "run"
    code = fault + "from pico_lab.__main__ import cli\ncli()\n"  # python -m pico_lab, with the fault
    args = ["+experiment=smoke", f"paths.root_dir={tmp_path}", f"hydra.run.dir={run}",
            "callbacks.evaluator.figures=false"]
    result = subprocess.run([sys.executable, "-c", code, *args], cwd=REPO, capture_output=True, text=True,
                            timeout=300, env={**os.environ, "HYDRA_FULL_ERROR": "0", "WANDB_MODE": "disabled"})
    assert result.returncode == 1, result.stderr[-3000:]
    assert "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith(f"error: cannot write {run / victim}: No space left on device ("), last
    assert "free on its file system" in last
    assert last.removeprefix("error: ") in (run / "__main__.log").read_text()
    assert not list(run.rglob("*.npy")) and not list(run.rglob("*.tmp")), "no partial file is left"


# --- task=report on tampered predictions -----------------------------------------------------------------------

@pytest.fixture
def run_dir(tmp_path) -> Path:
    """A run dir with predictions of 8 images under a data root (their images are never needed here)."""
    tmp_path = tmp_path.resolve()
    predictions = PredictionWriter(tmp_path / "run" / "predictions")
    predictions.append(_batch([str(tmp_path / "data" / f"Ring/img{i}.png") for i in range(8)]))
    predictions.close({"image_threshold": None, "data_root": str(tmp_path / "data"),
                       "settings": {"bootstrap_samples": 10}})
    return tmp_path / "run"


def _report(run: Path):
    from pico_lab.tasks.report import report_run

    with pytest.raises(DataError) as info:  # a user error: the command line prints it as one error line
        report_run(run)
    assert "\n" not in str(info.value)
    return str(info.value)


def test_report_refuses_a_path_outside_data_root_before_opening_any_image(run_dir, monkeypatch):
    from pico_lab.reports import figures

    opened = []
    monkeypatch.setattr(figures.cv2, "imread", lambda path, *a: opened.append(path))
    table = run_dir / "predictions" / "predictions.csv"
    table.write_text(table.read_text().replace("Ring/img3.png", "../../etc/passwd"))
    message = _report(run_dir)
    assert "row 3 path '../../etc/passwd' points outside data_root" in message and str(table) in message
    assert opened == []


@pytest.mark.slow
def test_report_on_a_damaged_meta_json_is_one_line(run_dir, cli):
    meta = run_dir / "predictions" / "meta.json"
    meta.write_text(meta.read_text()[:40])
    assert _report(run_dir).startswith(f"{meta}: not valid JSON (")
    result = cli("task=report", f"run={run_dir}", f"paths.root_dir={run_dir.parent}")
    assert result.returncode == 1 and "Traceback" not in result.stderr
    assert result.stderr.strip().splitlines()[-1].startswith(f"error: {meta}: not valid JSON (")


def test_report_on_a_maps_file_that_cannot_be_memory_mapped_is_one_line(run_dir):
    maps = run_dir / "predictions" / "maps.npy"
    np.save(maps, np.array([{"a": 1}] * 8, dtype=object), allow_pickle=True)
    assert _report(run_dir).startswith(f"{maps}: not a readable .npy array (")


def test_report_names_a_nan_by_its_image(run_dir):
    maps = np.load(run_dir / "predictions" / "maps.npy", mmap_mode="r+")
    maps[5, 2, 3] = np.nan
    maps.flush()
    del maps
    message = _report(run_dir)
    assert f"row 5 ({run_dir.parent / 'data' / 'Ring/img5.png'}: Ring object 002 A000 I04)" in message
    assert "index" not in message


@pytest.mark.parametrize("settings, expected", [
    ({"bootstrap_samplez": 10}, "settings.bootstrap_samplez is not an evaluation setting"),
    ({"fpr_limit": "0.3"}, "settings.fpr_limit='0.3' is a str; expected float"),
    (["pixel"], "settings is a list; expected a mapping"),
])
def test_report_on_edited_evaluation_settings_is_one_line(run_dir, settings, expected):
    meta = run_dir / "predictions" / "meta.json"
    meta.write_text(json.dumps({**json.loads(meta.read_text()), "settings": settings}))
    assert _report(run_dir).startswith(f"{meta}: {expected}")
