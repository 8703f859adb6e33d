"""``task=export ckpt=PATH``: the trained model as ONNX (image -> anomaly map, score, uncertainty).

The exported graph takes a float32 batch (B, 3, S, S) in [0, 1] at the training image size and
returns the anomaly map at the evaluation size, the score and the uncertainty. The encoder is
exported in fp32 (bf16 autocast does not export); ``tests/test_predict_export.py`` checks the ONNX Runtime
map against PyTorch's to < 1e-3. The tracer's ``TracerWarning`` lines (Python values read from tensors, fixed in
the graph at the traced size) are not shown: the graph is meant for that size, and that test checks its output.
``model.onnx`` goes to ``outputs/export/<time>/`` (``hydra.run.dir``: conf/hydra/default.yaml), named in the last
log line.
"""

from __future__ import annotations

import logging
import warnings
from pathlib import Path

import torch
from omegaconf import DictConfig
from torch import Tensor, nn

from pico_lab.models.loading import CheckpointError, load_module
from pico_lab.registry import register
from pico_lab.tasks.common import ConfigError, output_dir

log = logging.getLogger(__name__)


class ExportWrapper(nn.Module):
    """Tensor-in, tensors-out view of an AnomalyModule (ONNX has no dict batches)."""

    def __init__(self, module: nn.Module, map_size: int, category: str | None = None) -> None:
        super().__init__()
        self.module, self.map_size, self.category = module, map_size, category

    def forward(self, image: Tensor) -> tuple[Tensor, Tensor, Tensor]:
        mask = torch.zeros(image.shape[0], 1, self.map_size, self.map_size)
        batch = {"image": image, "mask": mask}
        if self.category:  # a per-class model (PatchCore's banks): the graph holds this class's bank only
            batch["category"] = [self.category] * image.shape[0]
        out = self.module.model.predict(batch)
        return out["anomaly_map"], out["pred_score"], out["uncertainty"]


def fp32_everywhere(module: nn.Module) -> None:
    for sub in module.modules():
        if getattr(sub, "precision", None) == "bf16":
            sub.precision = "fp32"


def export_onnx(
    ckpt: str | Path, path: Path, opset: int = 18, category: str | None = None
) -> tuple[ExportWrapper, Tensor]:
    """Write ``path``; returns the wrapper and the example input used (for equivalence checks).

    ``category``: the class whose memory bank a per-class model (PatchCore) exports."""
    module = load_module(ckpt)
    fp32_everywhere(module)
    data = module.hparams["config"]["data"]
    size, map_size = int(data.get("image_size", 224)), int(data.get("mask_size", data.get("image_size", 224)))
    wrapper = ExportWrapper(module, map_size, category).eval()
    example = torch.rand(1, 3, size, size, generator=torch.Generator().manual_seed(0))
    path.parent.mkdir(parents=True, exist_ok=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", torch.jit.TracerWarning)
        torch.onnx.export(
            wrapper,
            (example,),
            str(path),
            input_names=["image"],
            output_names=["anomaly_map", "pred_score", "uncertainty"],
            dynamic_axes={"image": {0: "batch"}, "anomaly_map": {0: "batch"}, "pred_score": {0: "batch"},
                          "uncertainty": {0: "batch"}},
            opset_version=opset,
            dynamo=False,
        )
    describe_onnx(path, {
        "image_threshold": f"{float(module.image_threshold):.9g}",
        "input_range": "[0, 1]",
        "input_layout": "float32 (batch, 3, height, width), RGB",
        "input_size": f"{size}x{size}",
        "map_size": f"{map_size}x{map_size}",
        "decision": "anomalous iff pred_score > image_threshold (fixed on the validation split)",
        "model": str(module.hparams["config"]["model"].get("_target_", "")),
        "category": category or "",
    })
    return wrapper, example


def describe_onnx(path: Path, metadata: dict[str, str]) -> None:
    """Metadata that travels with the file, and fixed names for the map's spatial dimensions."""
    import onnx

    model = onnx.load(str(path))
    for key, value in metadata.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    for output in model.graph.output:
        dims = output.type.tensor_type.shape.dim
        for dim, name in zip(dims[1:], ("channel", "height", "width") if len(dims) == 4 else ()):
            if dim.dim_param:  # a generated name such as MatMulanomaly_map_dim_2: name it
                dim.dim_param = name
    onnx.save(model, str(path))


@register("task", "export")
def export(cfg: DictConfig) -> str:
    """``model.onnx`` of the weights of ``ckpt`` (:func:`export_onnx`) in the run folder."""
    if not cfg.get("ckpt"):
        raise ConfigError("task=export needs ckpt=PATH (a checkpoint written by task=train)")
    target = output_dir(cfg) / "model.onnx"
    try:
        export_onnx(cfg.ckpt, target, category=cfg.get("category"))
    except CheckpointError as err:
        raise ConfigError(str(err)) from err
    log.info("exported %s to %s", cfg.ckpt, target)
    return str(target)
