"""task=predict on new images (one corrupt file), safe checkpoint loading, ONNX export equivalence."""

from __future__ import annotations

import csv

import cv2
import numpy as np
import onnxruntime as ort
import pytest
import torch

from pico_lab.models.loading import CheckpointError, load_module, read_checkpoint
from pico_lab.tasks.export import export_onnx


@pytest.mark.slow
def test_predict_folder_skips_corrupt_file(cli, tmp_path, smoke_checkpoint):
    images = tmp_path / "images"
    images.mkdir()
    rng = np.random.default_rng(0)
    cv2.imwrite(str(images / "rgb_big.png"), (rng.random((61, 90, 3)) * 255).astype(np.uint8))
    cv2.imwrite(str(images / "grey.png"), (rng.random((40, 40)) * 255).astype(np.uint8))
    good = cv2.imencode(".png", (rng.random((32, 32, 3)) * 255).astype(np.uint8))[1].tobytes()
    (images / "broken.png").write_bytes(good[: len(good) // 3])
    result = cli("task=predict", f"ckpt={smoke_checkpoint}", f"input={images}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "predicted 2 image(s) in 1 batch(es), skipped 1" in result.stdout
    (table,) = (tmp_path / "outputs").rglob("predictions.csv")
    rows = list(csv.DictReader(table.open()))
    assert {r["path"].split("/")[-1] for r in rows} == {"rgb_big.png", "grey.png"}
    assert all(r["decision"] in ("normal", "anomalous") for r in rows), "threshold from the checkpoint"
    overlay = cv2.imread(str(table.parent / "overlays" / "rgb_big.png.png"))
    assert overlay.shape[0] > 61 and overlay.shape[1] > 90  # the input's size + caption + colour bar
    assert "broken.png" in (table.parent / "skipped.txt").read_text()


@pytest.mark.slow
def test_predict_bad_inputs_have_clear_messages(cli, tmp_path, smoke_checkpoint):
    empty = tmp_path / "empty"
    empty.mkdir()
    result = cli("task=predict", f"ckpt={smoke_checkpoint}", f"input={empty}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0 and "no image files" in result.stderr
    result = cli(
        "task=predict", f"ckpt={smoke_checkpoint}", f"input={empty}", "model=pico", f"paths.root_dir={tmp_path}"
    )
    assert result.returncode != 0 and "but the config asks for" in result.stderr
    junk = tmp_path / "junk.ckpt"
    junk.write_bytes(b"not a checkpoint")
    result = cli("task=predict", f"ckpt={junk}", f"input={empty}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0 and "is not a torch checkpoint" in result.stderr


def test_checkpoint_cannot_instantiate_arbitrary_targets(tmp_path, smoke_checkpoint):
    checkpoint = read_checkpoint(smoke_checkpoint)
    checkpoint["hyper_parameters"]["config"]["model"]["_target_"] = "os.system"
    evil = tmp_path / "evil.ckpt"
    torch.save(checkpoint, evil)
    with pytest.raises(CheckpointError, match="refuses to instantiate 'os.system'"):
        load_module(evil)


def test_onnx_export_reproduces_the_anomaly_map(tmp_path, smoke_checkpoint):
    path = tmp_path / "model.onnx"
    wrapper, example = export_onnx(smoke_checkpoint, path)
    with torch.no_grad():
        expected = wrapper(example)[0].numpy()
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    got = session.run(["anomaly_map"], {"image": example.numpy()})[0]
    assert got.shape == expected.shape
    assert np.abs(got - expected).max() < 1e-3


@pytest.mark.slow
def test_predict_lists_every_skipped_file_and_never_collides_names(cli, tmp_path, smoke_checkpoint):
    images = tmp_path / "mixed"
    images.mkdir()
    rng = np.random.default_rng(1)
    picture = (rng.random((30, 40, 3)) * 255).astype(np.uint8)
    cv2.imwrite(str(images / "x.png"), picture)
    cv2.imwrite(str(images / "x.jpg"), picture)
    cv2.imwrite(str(images / "y.png"), picture[:, ::-1])
    (images / "notes.txt").write_text("not an image")
    good = cv2.imencode(".png", picture)[1].tobytes()
    (images / "broken.png").write_bytes(good[: len(good) // 3])
    result = cli("task=predict", f"ckpt={smoke_checkpoint}", f"input={images}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    assert "predicted 3 image(s) in 1 batch(es), skipped 2" in result.stdout
    (table,) = tmp_path.rglob("predictions.csv")
    out = table.parent
    skipped = (out / "skipped.txt").read_text()
    assert "notes.txt: not an image file" in skipped and "broken.png: not a readable image" in skipped
    overlays = sorted(p.name for p in (out / "overlays").iterdir())
    assert overlays == ["x.jpg.png", "x.png.png", "y.png.png"], "x.jpg and x.png keep separate outputs"


@pytest.mark.slow
def test_predict_overlay_has_colour_bar_and_caption_on_one_scale(cli, tmp_path, smoke_checkpoint):
    from pico_lab.tasks.predict import colour_scale

    low, high = colour_scale(threshold=0.4, maps=[np.array([0.1, 0.9]), np.array([0.3])])
    assert (low + high) / 2 == pytest.approx(0.4), "the threshold sits mid-scale"
    assert low <= 0.1 and high >= 0.9
    images = tmp_path / "one"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), (np.random.default_rng(2).random((50, 60, 3)) * 255).astype(np.uint8))
    result = cli("task=predict", f"ckpt={smoke_checkpoint}", f"input={images}", f"paths.root_dir={tmp_path}")
    assert result.returncode == 0, result.stderr[-3000:]
    (overlay,) = tmp_path.rglob("overlays/a.png.png")
    picture = cv2.imread(str(overlay))
    assert picture.shape[0] > 50 and picture.shape[1] > 60, "caption below, colour bar beside the image"
    caption = picture[50:]
    assert caption.std() > 0, "a caption is drawn (score, threshold, decision)"


def test_onnx_carries_threshold_input_range_and_named_dims(tmp_path, smoke_checkpoint):
    import onnx

    path = tmp_path / "model.onnx"
    export_onnx(smoke_checkpoint, path)
    model = onnx.load(str(path))
    meta = {p.key: p.value for p in model.metadata_props}
    assert {"image_threshold", "input_range", "input_size", "map_size", "model"} <= set(meta)
    assert meta["input_range"] == "[0, 1]" and float(meta["image_threshold"]) == float(meta["image_threshold"])
    dims = {o.name: [d.dim_param or d.dim_value for d in o.type.tensor_type.shape.dim] for o in model.graph.output}
    assert dims["anomaly_map"][0] == "batch" and dims["pred_score"] == ["batch"]
    assert not any(isinstance(d, str) and d.startswith("MatMul") for v in dims.values() for d in v)
