"""Load a trained model from a checkpoint without trusting it (docs/reliability.md "Files that could carry code").

Checkpoints are read with ``torch.load(weights_only=True)`` (no unpickling of code). That is not
enough: a checkpoint of plain containers can still name any callable for Hydra to build. So the model
is rebuilt from the stored config only after :mod:`pico_lab.safe_config` passed it (no interpolation,
every ``_target_`` a registered plugin or an allowed object), and what is built is that plain copy.
"""

from __future__ import annotations

import pickle
import zipfile
from pathlib import Path
from typing import Any

import torch
from hydra.utils import instantiate

from pico_lab.errors import CheckpointError
from pico_lab.models.module import AnomalyModule
from pico_lab.safe_config import refuse_interpolations, stored_config


def _targets(node: Any) -> list[str]:
    if isinstance(node, dict):
        found = [node["_target_"]] if "_target_" in node else []
        return found + [t for v in node.values() for t in _targets(v)]
    if isinstance(node, list):
        return [t for v in node for t in _targets(v)]
    return []


def read_checkpoint(path: str | Path) -> dict:
    """The checkpoint's dict, read weights-only; a :class:`CheckpointError` (one line) says what is wrong."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist" + (" (a directory)" if path.is_dir() else ""))
    size = path.stat().st_size
    if size == 0:
        raise CheckpointError(f"checkpoint {path} is empty (0 bytes)")
    if not zipfile.is_zipfile(path):
        raise CheckpointError(
            f"checkpoint {path} is not a torch checkpoint ({size} bytes, not the zip archive torch.save writes): "
            "truncated, or another kind of file"
        )
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        raise CheckpointError(
            f"checkpoint {path} holds objects other than tensors and plain containers, which PiCo-Lab never writes "
            "and never unpickles (it loads weights only): not a checkpoint of task=train"
        ) from err
    except (RuntimeError, EOFError, zipfile.BadZipFile, OSError) as err:
        reason = str(err).strip().splitlines()[0] if str(err).strip() else type(err).__name__
        raise CheckpointError(
            f"checkpoint {path} cannot be read ({size} bytes; truncated or damaged?): {reason}"
        ) from err
    if not isinstance(checkpoint, dict) or "state_dict" not in checkpoint:
        raise CheckpointError(f"checkpoint {path} was not written by PiCo-Lab task=train (no state_dict)")
    if "config" not in checkpoint.get("hyper_parameters", {}):
        raise CheckpointError(
            f"checkpoint {path} was not written by PiCo-Lab task=train (no hyper_parameters.config for the model)"
        )
    # every reader of the stored config (its model, its data config, its sizes) gets resolved data only
    refuse_interpolations(checkpoint["hyper_parameters"], f"checkpoint {path}", "hyper_parameters")
    return checkpoint


def load_module(path: str | Path, expect_model: dict | None = None) -> AnomalyModule:
    """The AnomalyModule of a checkpoint, weights loaded strictly, in eval mode.

    ``expect_model``: the model config the caller intends to use; a different ``_target_`` or
    stage set is a clear error instead of a silent mismatch.
    """
    checkpoint = read_checkpoint(path)
    config = checkpoint["hyper_parameters"]["config"]
    model_cfg = config["model"]
    if expect_model is not None and _targets(expect_model) != _targets(model_cfg):
        raise CheckpointError(
            f"checkpoint {path} holds a model built from {_targets(model_cfg)[:4]}…, "
            f"but the config asks for {_targets(expect_model)[:4]}…"
        )
    model = instantiate(stored_config(model_cfg, f"checkpoint {path}", "hyper_parameters.config.model"),
                        _convert_="all")
    module = AnomalyModule(
        model=model,
        optimizer=torch.optim.AdamW,
        config=config,
        threshold_quantile=checkpoint["hyper_parameters"].get("threshold_quantile", 0.99),
    )
    missing, unexpected = module.load_state_dict(checkpoint["state_dict"], strict=False)
    if missing or unexpected:
        raise CheckpointError(
            f"checkpoint {path} does not match its model: missing {missing[:5]}, unexpected {unexpected[:5]}"
        )
    return module.eval()
