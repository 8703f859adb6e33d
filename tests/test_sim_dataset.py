"""PiCo-Sim generation: M2AD layout, manifest, determinism, resume after a kill, caching, CLI."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

from pico_lab.atomic_files import sha256_file
from pico_lab.data.m2ad import scan_m2ad
from pico_lab.data.pico_sim import PicoSimDataModule
from pico_lab.sim.dataset import IncompleteDataset, SimDatasetConfig, generate

TINY = {
    "name": "tiny",
    "categories": ["Holder", "Cube"],
    "good_objects": 3,
    "ng_objects": 2,
    "views": [0, 120, 240],
    "illuminations": ["I01", "I07"],
}


@pytest.fixture(scope="module")
def reference(tmp_path_factory) -> tuple[Path, dict]:
    """The tiny set rendered once by the datamodule (render-if-absent), uninterrupted."""
    data_dir = tmp_path_factory.mktemp("data")
    dm = PicoSimDataModule(str(data_dir), sim=TINY, image_size=64, mask_size=64, batch_size=4, num_workers=0)
    dm.prepare_data()
    root = data_dir / SimDatasetConfig.from_dict(TINY).directory_name()
    return root, json.loads((root / "manifest.json").read_text())


@pytest.mark.slow
def test_layout_and_manifest(reference):
    root, manifest = reference
    assert manifest["num_images"] == 2 * 5 * 3 * 2
    for rel, sha in manifest["files"].items():
        assert sha256_file(root / rel) == sha
    assert sorted(p.name for p in (root / "Cube/NG/003").iterdir()) == sorted(
        f"A{v:03d}_{i}.png" for v in (0, 120, 240) for i in ("I01", "I07"))
    assert sorted(p.name for p in (root / "Cube/GT/004").iterdir()) == ["A000_mask.png", "A120_mask.png",
                                                                         "A240_mask.png"]
    assert not (root / "Cube/GT/000").exists()  # Good objects have no masks
    obj = next(o for o in manifest["objects"] if o["category"] == "Holder" and o["status"] == "NG")
    assert obj["defect"]["type"] in ("scratch", "crack", "stain", "bump", "missing")
    assert {"arm_q", "tilt_deg", "angle_deg", "mask_pixels"} <= set(obj["views"][0])
    assert manifest["config"]["seed"] == 0 and len(manifest["config_hash"]) == 64
    for category in ("Holder", "Cube"):
        sheet = cv2.imread(str(root / "_contact_sheets" / f"{category}.png"))
        assert sheet.shape[1] == 3 * 128 and sheet.shape[0] == 2 * 2 * 128 + 4


def test_masks_are_empty_where_the_view_misses_the_defect(reference):
    root, manifest = reference
    for obj in (o for o in manifest["objects"] if o["status"] == "NG"):
        pixels = []
        for view in obj["views"]:
            mask = cv2.imread(str(root / obj["category"] / "GT" / obj["object"] / f"{view['view']}_mask.png"), 0)
            assert set(np.unique(mask)) <= {0, 255}
            assert int((mask > 0).sum()) == view["mask_pixels"]
            pixels.append(view["mask_pixels"])
        assert max(pixels) >= 60  # min_visible_pixels
    all_views = [v["mask_pixels"] for o in manifest["objects"] if o["status"] == "NG" for v in o["views"]]
    assert 0 in all_views  # some views of NG objects do not see the defect: normal images of anomalous objects


def test_reader_on_the_rendered_set(reference):
    root, manifest = reference
    train, test = scan_m2ad(root)
    assert len(train) == 2 * 1 * 6 and len(test) == 2 * 4 * 6  # int(0.6 * 3) = 1 train object per class
    by_view = {(o["category"], o["object"], v["view"]): v["mask_pixels"] > 0
               for o in manifest["objects"] if o["status"] == "NG" for v in o["views"]}
    for r in test:
        if r.object_label:
            assert r.label == int(by_view[(r.category, r.object[3:], r.view)])


@pytest.mark.slow
def test_generation_is_deterministic_and_resumes_after_a_kill(reference, tmp_path):
    ref_root, ref = reference
    root = tmp_path / "killed"
    script = (
        "import sys; from pathlib import Path; from pico_lab.sim.dataset import SimDatasetConfig, generate; "
        f"generate(SimDatasetConfig.from_dict({TINY!r}), Path(sys.argv[1]))"
    )
    proc = subprocess.Popen([sys.executable, "-c", script, str(root)], env={**os.environ, "MUJOCO_GL": "egl"})
    deadline = time.time() + 120
    while time.time() < deadline and not list((root / ".progress").glob("Holder__00[3-4].json")):
        time.sleep(0.02)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (root / "manifest.json").exists(), "the run finished before it could be interrupted"
    done_before = len(list((root / ".progress").glob("*.json")))
    assert 0 < done_before < 10
    # a half-written PNG under a final name, as a careless writer would leave it
    victim = root / "Cube/Good/001/A000_I01.png"
    victim.parent.mkdir(parents=True, exist_ok=True)
    victim.write_bytes(b"\x89PNG\r\n\x1a\n" + b"\x00" * 20)
    (victim.parent / "A120_I01.png.tmp").write_bytes(b"partial")
    rendered = []
    manifest = generate(SimDatasetConfig.from_dict(TINY), root, on_object=rendered.append)
    assert len(rendered) == 10 - done_before  # finished objects were not rendered again
    assert manifest["files"] == ref["files"]  # same bytes as the uninterrupted run
    for rel in ref["files"]:
        assert (root / rel).read_bytes() == (ref_root / rel).read_bytes()
    assert not list(root.rglob("*.tmp"))
    assert (root / "_contact_sheets/Cube.png").read_bytes() == (ref_root / "_contact_sheets/Cube.png").read_bytes()


@pytest.mark.slow
def test_parallel_render_processes_give_the_same_bytes(reference, tmp_path):
    _, ref = reference
    seen = []
    manifest = generate(SimDatasetConfig.from_dict(TINY), tmp_path / "parallel", on_object=seen.append, processes=2)
    assert manifest["files"] == ref["files"] and len(seen) == 10


def _crashing_worker(times: int) -> str:
    """A render process's code that kills itself with SIGSEGV on its first ``times`` starts (counted in a file beside
    the set, replaced whole: the two render processes read it while the other writes), as the GL stack has done
    mid-render on some hosts, and renders after that."""
    return ("import os, pathlib, signal, sys\n"
            "count = pathlib.Path(sys.argv[2]).parent / 'crashes'\n"
            "n = int(count.read_text()) if count.exists() else 0\n"
            f"if n < {times}:\n"
            "    mine = count.with_name(f'crashes.{os.getpid()}'); mine.write_text(str(n + 1))\n"
            "    os.replace(mine, count); os.kill(os.getpid(), signal.SIGSEGV)\n"
            "from pico_lab.sim.dataset import _worker_main; _worker_main()")


@pytest.mark.slow
def test_a_crashed_render_process_is_restarted_and_the_bytes_are_the_same(reference, tmp_path, monkeypatch, caplog):
    import pico_lab.sim.dataset as dataset

    _, ref = reference
    monkeypatch.setattr(dataset, "WORKER_CODE", _crashing_worker(1))
    with caplog.at_level("WARNING", logger="pico_lab.sim.dataset"):
        manifest = generate(SimDatasetConfig.from_dict(TINY), tmp_path / "set", processes=2)
    assert manifest["files"] == ref["files"]
    assert "killed by SIGSEGV" in caplog.text and "restarting it on its" in caplog.text


def test_a_render_process_that_keeps_crashing_fails_in_one_line_naming_the_object(tmp_path, monkeypatch):
    import pico_lab.sim.dataset as dataset

    monkeypatch.setattr(dataset, "WORKER_CODE", _crashing_worker(100))
    with pytest.raises(RuntimeError, match=r"failed at \[\('Holder/000', -11\).*after 2 restarts.*rerun goes on"):
        generate(SimDatasetConfig.from_dict({**TINY, "categories": ["Holder"]}), tmp_path / "set", processes=2)


def test_cached_set_is_reused_and_a_different_config_refused(reference):
    root, _ = reference
    before = (root / "manifest.json").stat().st_mtime_ns
    dm = PicoSimDataModule(str(root.parent), sim=TINY, image_size=64, mask_size=64, batch_size=4, num_workers=0)
    start = time.perf_counter()
    dm.setup("fit")
    assert time.perf_counter() - start < 5.0 and (root / "manifest.json").stat().st_mtime_ns == before
    batch = next(iter(dm.train_dataloader()))
    assert batch["image"].shape == (4, 3, 64, 64) and set(batch["category"]) <= {"Holder", "Cube"}
    other = SimDatasetConfig.from_dict({**TINY, "seed": 1})
    assert other.directory_name() != root.name
    with pytest.raises(IncompleteDataset, match="holds PiCo-Sim config"):
        generate(other, root)
    with pytest.raises(ValueError, match=r"unknown key\(s\) \['colour'\]"):
        SimDatasetConfig.from_dict({"colour": 1})
    with pytest.raises(ValueError, match="views"):
        SimDatasetConfig.from_dict({"views": [0, 45]})


@pytest.mark.slow
def test_make_data_cli(cli, tmp_path, capsys):
    args = ["task=make_data", "data=pico_sim", f"data.data_dir={tmp_path}", "data.sim.categories=[Ring]",
            "data.sim.good_objects=1", "data.sim.ng_objects=1", "data.sim.views=[0,270]",
            "data.sim.illuminations=[I04]"]
    result = cli(*args, f"hydra.run.dir={tmp_path}/run")
    assert result.returncode == 0, result.stderr[-2000:]
    summary = json.loads((tmp_path / "run" / "make_data.json").read_text())
    assert summary["num_images"] == 4 and Path(summary["root"]).parent == tmp_path
    assert (Path(summary["root"]) / "Ring/GT/001/A270_mask.png").exists()
    assert "rendering: 2/2 objects" in (tmp_path / "run" / "__main__.log").read_text()  # progress in the log file
    # the same config again (in-process, same task function): the cached set is reused
    from pico_lab.configs import compose_config
    from pico_lab.tasks.common import ConfigError
    from pico_lab.tasks.make_data import make_data

    again = make_data(compose_config([*args, f"paths.output_dir={tmp_path}/run2"]))
    assert again["objects_rendered"] == 0 and again["root"] == summary["root"]
    assert "already complete (cached)" in capsys.readouterr().out
    with pytest.raises(ConfigError, match="use data=pico_sim"):
        make_data(compose_config(["task=make_data", "data=synthetic", f"paths.output_dir={tmp_path}/run3"]))
