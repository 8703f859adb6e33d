"""A stored config is data, never code: a tampered checkpoint or sweep file cannot make Hydra run anything.

Each payload, if it were instantiated, would unpickle an object whose ``__reduce__`` creates a marker file
(the ``live_payloads`` fixture checks that it does). Every route that builds a stored config
(checkpoint model, active's data config, report's sweep tables, predict, export) must refuse it in one
line naming the target and the file, and the marker must not appear.
"""

from __future__ import annotations

import pickle
from pathlib import Path

import cv2
import numpy as np
import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from pico_lab.errors import CheckpointError, ConfigError
from pico_lab.models.loading import load_module, read_checkpoint
from pico_lab.safe_config import stored_config

REPO = Path(__file__).resolve().parent.parent
#: torch.nn.* was allowed by string prefix; from there attributes walk to torch.load, io.BytesIO, bytes.fromhex.
WALK = "torch.nn.functional."


class _Touch:
    """Unpickling it creates ``marker``: the proof that a payload ran."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def walk_payload(marker: Path) -> dict:
    """``torch.load(f=io.BytesIO(bytes.fromhex(PICKLE)), weights_only=False)``, every name under torch.nn."""
    data = pickle.dumps(_Touch(marker)).hex()
    return {
        "_target_": f"{WALK}torch.load",
        "f": {
            "_target_": f"{WALK}importlib._bootstrap_external._io.BytesIO",
            "_args_": [{"_target_": f"{WALK}dataclasses.builtins.bytes.fromhex", "_args_": [data]}],
        },
        "weights_only": False,
    }


def interpolation_payload(marker: Path) -> str:
    """The same call, built by an ``oc.create`` interpolation that Hydra resolves inside ``instantiate``."""
    data = pickle.dumps(_Touch(marker)).hex()
    return ("${oc.create:{_target_: torch.load, f: {_target_: io.BytesIO, _args_: [{_target_: "
            f"builtins.bytes.fromhex, _args_: [{data}]}}]}}, weights_only: false}}}}")


PAYLOADS = {"walk": walk_payload, "interpolation": interpolation_payload}


def tampered(smoke_checkpoint: Path, tmp_path: Path, part: str, key: str, value) -> Path:
    """A copy of the real checkpoint with ``hyper_parameters.config.<part>.<key> = value``."""
    checkpoint = read_checkpoint(smoke_checkpoint)
    checkpoint["hyper_parameters"]["config"][part][key] = value
    path = tmp_path / "tampered.ckpt"
    torch.save(checkpoint, path)
    return path


def assert_refused(message: str, target: str, file: Path, marker: Path) -> None:
    assert not marker.exists(), "the payload ran"
    assert "\n" not in message and target in message and str(file) in message, message


@pytest.fixture(scope="module", autouse=True)
def live_payloads(tmp_path_factory) -> None:
    """Without the gate both payloads run (and the user sees only 'Invalid magic number'): a refusal below
    is the gate's doing, not a payload that could never have worked."""
    folder = tmp_path_factory.mktemp("live")
    for name, payload in PAYLOADS.items():
        marker = folder / f"marker_{name}"
        with pytest.raises(Exception, match="magic number"):
            instantiate({"photometric": payload(marker)})
        assert marker.exists(), f"the {name} payload no longer runs: the tests below would prove nothing"


@pytest.mark.slow
@pytest.mark.parametrize("where", ["nested", "partial_args"])
def test_a_prefix_walk_in_the_model_is_refused(smoke_checkpoint, tmp_path, where):
    assert load_module(smoke_checkpoint).model is not None  # the untampered checkpoint loads
    marker = tmp_path / "marker"
    value = walk_payload(marker)
    if where == "partial_args":  # hidden in the positional arguments of a registered stage
        value = {"_target_": "pico_lab.models.stages.IdentityStage", "_partial_": True, "_args_": [value]}
    evil = tampered(smoke_checkpoint, tmp_path, "model", "photometric", value)
    with pytest.raises(CheckpointError) as info:
        load_module(evil)
    assert_refused(str(info.value), f"{WALK}torch.load", evil, marker)


def test_an_interpolation_in_the_model_is_refused(smoke_checkpoint, tmp_path):
    marker = tmp_path / "marker"
    evil = tampered(smoke_checkpoint, tmp_path, "model", "photometric", interpolation_payload(marker))
    with pytest.raises(CheckpointError) as info:
        load_module(evil)
    assert_refused(str(info.value), "torch.load", evil, marker)


def test_a_target_that_is_not_a_string_is_refused(smoke_checkpoint, tmp_path):
    evil = tampered(smoke_checkpoint, tmp_path, "model", "photometric", {"_target_": ["torch.load"]})
    with pytest.raises(CheckpointError, match=r"photometric\._target_ is a list"):
        load_module(evil)


@pytest.mark.parametrize("payload", sorted(PAYLOADS))
def test_the_active_tasks_data_config_is_refused(smoke_checkpoint, tmp_path, payload):
    """``+experiment=active ckpt=...`` builds the checkpoint's data config (and its environments read it)."""
    from pico_lab.active import experiment

    marker = tmp_path / "marker"
    evil = tampered(smoke_checkpoint, tmp_path, "data", "augment", PAYLOADS[payload](marker))
    with pytest.raises(ConfigError) as info:
        experiment.validation_records(experiment.data_config(OmegaConf.create({"ckpt": str(evil)})))
    assert_refused(str(info.value), "torch.load", evil, marker)


@pytest.mark.parametrize("payload", sorted(PAYLOADS))
def test_task_report_refuses_a_tampered_sweep_file(tmp_path, payload):
    """A sweep's table callback is rebuilt from ``multirun.yaml``; an argument of a real table is the payload."""
    from pico_lab.tasks.report import report

    marker, sweep = tmp_path / "marker", tmp_path / "sweep"
    sweep.mkdir()
    table = {"_target_": "pico_lab.reports.sweep_table.SweepTable", "name": "seeds",
             "row_key": PAYLOADS[payload](marker)}
    (sweep / "multirun.yaml").write_text(OmegaConf.to_yaml({"hydra": {"callbacks": {"table": table}}}))
    with pytest.raises(ConfigError) as info:
        report(OmegaConf.create({"run": str(sweep)}))
    assert_refused(str(info.value), "torch.load", sweep / "multirun.yaml", marker)


@pytest.mark.slow
def test_task_predict_refuses_a_tampered_checkpoint_in_one_line(cli, smoke_checkpoint, tmp_path):
    marker, images = tmp_path / "marker", tmp_path / "images"
    images.mkdir()
    cv2.imwrite(str(images / "a.png"), np.full((32, 32, 3), 128, np.uint8))
    evil = tampered(smoke_checkpoint, tmp_path, "model", "photometric", walk_payload(marker))
    result = cli("task=predict", f"ckpt={evil}", f"input={images}", f"paths.root_dir={tmp_path}")
    assert result.returncode != 0 and "Traceback" not in result.stderr
    last = result.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ")
    assert_refused(last, f"{WALK}torch.load", evil, marker)


@pytest.mark.parametrize("payload", sorted(PAYLOADS))
def test_task_export_refuses_a_tampered_checkpoint(smoke_checkpoint, tmp_path, payload):
    from pico_lab.tasks.export import export

    marker, out = tmp_path / "marker", tmp_path / "out"
    evil = tampered(smoke_checkpoint, tmp_path, "model", "photometric", PAYLOADS[payload](marker))
    with pytest.raises(ConfigError) as info:
        export(OmegaConf.create({"ckpt": str(evil), "paths": {"output_dir": str(out)}}))
    assert_refused(str(info.value), "torch.load", evil, marker)
    assert not (out / "model.onnx").exists()


@pytest.mark.slow
def test_every_committed_run_config_and_sweep_table_passes_the_gate():
    """What a checkpoint of each reference run stores (its resolved model, data, optimizer and scheduler) and
    each reference sweep's table callbacks are accepted: every committed run still loads."""
    reference = REPO / "outputs" / "reference"
    runs, sweeps, refused = sorted(reference.rglob(".hydra/config.yaml")), sorted(reference.rglob("multirun.yaml")), []
    assert len(runs) >= 90, "the reference runs are missing: nothing would be checked"
    for path in runs:
        cfg = OmegaConf.load(path)
        for part in ("model", "data", "optimizer", "scheduler"):
            node = cfg.get(part)
            if node is None and part in ("optimizer", "scheduler"):  # e.g. a run without a schedule
                continue
            try:  # a run without a model or data config fails here too: it is no reference run
                stored_config(OmegaConf.to_container(node, resolve=True), str(path), part)
            except ValueError as err:
                refused.append(f"{path}: {part}: {err}")
    for path in sweeps:
        callbacks = OmegaConf.to_container(OmegaConf.load(path), resolve=False)["hydra"].get("callbacks") or {}
        for name, spec in callbacks.items():
            try:
                stored_config(spec, str(path), f"hydra.callbacks.{name}", ConfigError)
            except ConfigError as err:
                refused.append(str(err))
    assert not refused, "\n".join(refused[:5])


@pytest.mark.slow
def test_committed_jobs_of_the_moved_anomalib_adapters_build_the_moved_classes():
    """Runs recorded before the anomalib adapters moved to baselines/anomalib/ name pico_lab.bench.anomalib_*: the
    gate passes them and what it returns names the moved objects, the registered plugins."""
    from hydra.utils import get_object

    from pico_lab import registry
    from pico_lab.safe_config import MOVED_TARGETS

    checked = 0
    for path in sorted((REPO / "outputs" / "reference").rglob(".hydra/config.yaml")):
        cfg = OmegaConf.load(path)
        if cfg.model.get("_target_") not in MOVED_TARGETS:
            continue
        for part in ("model", "scheduler"):
            node = cfg.get(part)
            if node is None:
                continue
            recorded = node.get("_target_")
            plain = stored_config(OmegaConf.to_container(node, resolve=True), str(path), part)
            assert plain["_target_"] == MOVED_TARGETS.get(recorded, recorded), path
            if part == "model":
                built = get_object(plain["_target_"])
                assert any(entry.obj is built for entry in registry.entries("model")), path
            checked += 1
    assert checked, "no committed run of an anomalib adapter: nothing was checked"
