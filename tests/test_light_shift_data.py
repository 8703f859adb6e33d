"""The illumination shift's data side: ``data.train_illuminations`` / ``data.heldout_illuminations`` and
``+experiment=light_shift``.

Training, validation, pairs and every fit read the training lights only; the test split holds the test objects
under both lists; the object split is the full set's. The leak test runs PiCo (Stage I pre-training on), PatchCore
and MSFlow end to end on a rendered PiCo-Sim set and records every image the datasets open.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf

from pico_lab import hardware
from pico_lab.configs import compose_config, load_option
from pico_lab.data.m2ad import M2ADDataModule
from pico_lab.data.pico_sim import PicoSimDataModule
from pico_lab.errors import ConfigError
from tests.test_precision import _values

VIEWS = ("A000", "A030")
LIGHTS = ("I01", "I04", "I07")
SPLIT = {"train_illuminations": ["I04", "I01"], "heldout_illuminations": ["I07"]}  # order kept as configured
AMX = "fpu sse4_2 avx avx2 fma avx512f avx512bw amx_tile amx_bf16"  # a CPU where precision=auto picks bf16
METHODS = ["patchcore", "dinomaly", "pico_full", "pico_no_stage1", "msflow"]


def make_tree(root: Path, classes=("Cube", "Ring"), good=7, ng=3) -> Path:
    """An M2AD-layout tree of 8 px PNGs: every object under every view and light, NG masks in A000."""
    rng = np.random.default_rng(0)

    def png(path: Path, array: np.ndarray) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        assert cv2.imwrite(str(path), array)

    for cls in classes:
        for i in range(good + ng):
            status = "Good" if i < good else "NG"
            for view in VIEWS:
                for light in LIGHTS:
                    png(root / cls / status / f"{i:03d}" / f"{view}_{light}.png", rng.integers(0, 255, (8, 8, 3)))
                if status == "NG":
                    mask = np.zeros((8, 8), np.uint8)
                    mask[2:5, 2:5] = 255 if view == "A000" else 0
                    png(root / cls / "GT" / f"{i:03d}" / f"{view}_mask.png", mask)
    return root


def _module(root: Path, **keys) -> M2ADDataModule:
    dm = M2ADDataModule(str(root), verify="header", image_size=8, mask_size=8, batch_size=4, num_workers=0,
                        val_fraction=0.3, **keys)
    dm.setup("fit")
    return dm


def _objects(records) -> set:
    return {(r.category, r.object) for r in records}


@pytest.mark.parametrize(
    "keys,named",
    [
        ({"train_illuminations": ["I01", "I04"], "heldout_illuminations": ["I04"]}, "share I04"),
        ({"train_illuminations": ["I01"]}, "data.heldout_illuminations go together"),
        ({"heldout_illuminations": ["I07"]}, "data.train_illuminations and data.heldout_illuminations go together"),
        ({**SPLIT, "illuminations": ["I01"]}, "data.illuminations=[I01] cannot be set with"),
        ({"train_illuminations": ["I01"], "heldout_illuminations": ["I99"]}, "data.heldout_illuminations=[I99]: I99 "
         "is not a light of"),
        ({"train_illuminations": [], "heldout_illuminations": ["I07"]}, "data.train_illuminations=[] is empty"),
    ],
    ids=["overlap", "train_without_heldout", "heldout_without_train", "with_illuminations", "unknown", "empty"],
)
def test_a_split_that_cannot_work_is_one_line_naming_the_keys(tmp_path, keys, named):
    root = make_tree(tmp_path / "M2AD", classes=("Cube",), good=3, ng=1)
    with pytest.raises(ConfigError) as info:
        _module(root, **keys)
    message = str(info.value)
    assert named in message and "\n" not in message, message


def test_an_unknown_light_of_a_pico_sim_set_is_refused_before_anything_is_rendered(tmp_path):
    with pytest.raises(ConfigError) as info:
        PicoSimDataModule(str(tmp_path), sim={"illuminations": ["I01", "I04"]},
                          train_illuminations=["I01"], heldout_illuminations=["I10"])
    assert str(info.value).startswith("data.heldout_illuminations=[I10]: I10 is not a light of the PiCo-Sim set")
    assert not any(tmp_path.iterdir()), "nothing rendered"


def test_train_and_val_keep_the_training_lights_and_test_holds_both_over_the_full_sets_objects(tmp_path):
    root = make_tree(tmp_path / "M2AD")
    full, split = _module(root), _module(root, **SPLIT)
    assert full.illumination_split() is None
    assert split.illumination_split() == {"train": ["I04", "I01"], "heldout": ["I07"]}
    for side in ("train_records", "val_records", "test_records"):  # the object split is the full set's
        assert _objects(getattr(split, side)) == _objects(getattr(full, side)) != set(), side
    for side in ("train_records", "val_records"):
        assert {r.illumination for r in getattr(split, side)} == {"I01", "I04"}, side
        assert set(getattr(split, side)) == {r for r in getattr(full, side) if r.illumination != "I07"}, side
    assert set(split.test_records) == set(full.test_records)  # every test object under both lists
    assert {r.illumination for r in split.test_records} == set(LIGHTS)


def test_partners_and_every_loader_but_the_test_one_read_training_lights_only(tmp_path):
    dm = M2ADDataModule(str(make_tree(tmp_path / "M2AD")), verify="header", image_size=8, mask_size=8, batch_size=4,
                        num_workers=0, val_fraction=0.3, pairs="mixed", **SPLIT)
    dm.setup("fit")
    for name in ("train_dataloader", "val_dataloader", "fit_dataloader"):
        lights = set()
        for batch in getattr(dm, name)():
            lights.update(batch["illumination"])
            lights.update(batch["pair"]["illumination"] if "pair" in batch else [])
        assert lights == {"I01", "I04"}, name
    assert {light for batch in dm.test_dataloader() for light in batch["illumination"]} == set(LIGHTS)


# -- +experiment=light_shift -------------------------------------------------------------------------------------
def _job_config(cfg) -> dict:
    return OmegaConf.to_container(OmegaConf.masked_copy(cfg, [k for k in cfg if k != "hydra"]), resolve=True)


def test_the_sweep_is_the_pre_registered_one():
    cfg = compose_config(["+experiment=light_shift"])
    params = cfg.hydra.sweeper.params
    assert list(params) == ["seed", "+method"] and params.seed == "0,1,2"  # seeds outermost
    assert params["+method"].split(",") == METHODS
    assert sorted(p.stem for p in (Path(__file__).parents[1] / "conf" / "method").glob("*.yaml")) == sorted(METHODS)
    assert (cfg.data.train_illuminations, cfg.data.heldout_illuminations) == (["I01", "I10"], ["I04", "I07"])
    assert cfg.data.sim.name == "small" and cfg.experiment_name == "light_shift"
    assert cfg.hydra.runtime.choices.protocol == "uniform" and cfg.protocol_name == "uniform"
    assert (cfg.trainer.max_steps, cfg.trainer.max_epochs, cfg.data.batch_size, cfg.data.image_size) == (800, -1, 16,
                                                                                                        224)


@pytest.mark.parametrize("method", METHODS)
def test_every_method_composes_in_fp32_on_a_cpu_with_native_bf16(monkeypatch, method, tmp_path):
    monkeypatch.setattr(hardware, "cuda_capability", lambda: None)
    monkeypatch.setenv(hardware.CPU_FLAGS_ENV, AMX)
    cfg = compose_config(["+experiment=light_shift", f"+method={method}", f"paths.root_dir={tmp_path}",
                          f"paths.output_dir={tmp_path}"])
    job = _job_config(cfg)
    assert OmegaConf.select(cfg, "model.backbone.precision") == "fp32" and cfg.trainer.precision == 32
    found = [k for k, v in _values(job) if str(v).startswith("bf16") or (v == "auto" and "precision" in k)]
    assert not found, f"+method={method}: bf16 or auto left after resolution: {found}"
    model = {"pico_full": "pico", "pico_no_stage1": "pico"}.get(method, method)
    assert cfg.hydra.runtime.choices.model == model
    # the model node itself, in both orders: a sweep job puts its swept `+method=` before `+experiment=`, so an
    # experiment that also overrode /model built PiCo's pipeline for +method=patchcore there
    for order in (["+experiment=light_shift", f"+method={method}"], [f"+method={method}", "+experiment=light_shift"]):
        built = compose_config([*order, f"paths.root_dir={tmp_path}", f"paths.output_dir={tmp_path}"]).model._target_
        assert built == load_option("model", model)["_target_"], f"{order}: built {built}"
    assert cfg.get("ablation_variant") == {"pico_full": "d_full", "pico_no_stage1": "f_no_stage1"}.get(method)
    if method.startswith("pico"):
        stage = "RetinexStage" if method == "pico_full" else "IdentityStage"
        assert cfg.model.photometric._target_.endswith(stage) and cfg.model.losses.dir.weight == 0.1


def test_one_job_per_invocation_with_seed_and_method_on_the_command_line():
    """``+experiment=light_shift seed=0 +method=patchcore`` runs that one job of the grid: Hydra's basic sweeper
    lets a command-line value replace the sweep of the same key."""
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    cfg = compose_config(["+experiment=light_shift"])
    grid = [f"{key}={value}" for key, value in cfg.hydra.sweeper.params.items()]
    parser = OverridesParser.create()
    (everything,) = BasicSweeper.split_arguments(parser.parse_overrides(grid), None)
    assert len(everything) == 15
    (batch,) = BasicSweeper.split_arguments(parser.parse_overrides([*grid, "seed=0", "+method=patchcore"]), None)
    assert batch == [["seed=0", "+method=patchcore"]]


# -- the leak test -------------------------------------------------------------------------------------------------
READ_LOG = '''
"""Records every image the datasets open (and PIL.Image.open, as a safety net) with the trainer's loop."""
import PIL.Image
import lightning as L
import pico_lab.data.records as records

STATE = {"path": None, "trainer": None}


def _phase():
    trainer = STATE["trainer"]
    return "test" if trainer is not None and trainer.testing else str(getattr(trainer, "state", None) and
                                                                       trainer.state.stage)


def _logged(read):
    def wrapper(path, *args, **kwargs):
        if STATE["path"]:
            with open(STATE["path"], "a") as out:
                out.write(f"{_phase()}\\t{path}\\n")
        return read(path, *args, **kwargs)
    return wrapper


records.read_rgb = _logged(records.read_rgb)
PIL.Image.open = _logged(PIL.Image.open)


class ReadLog(L.Callback):
    """Logs to reads.tsv in the job's folder."""

    def __init__(self) -> None:
        from hydra.core.hydra_config import HydraConfig

        STATE["path"], STATE["trainer"] = f"{HydraConfig.get().runtime.output_dir}/reads.tsv", None

    def setup(self, trainer, pl_module, stage):
        STATE["trainer"] = trainer
'''

# One class, 5 Good (3 train: 1 of them validation) + 2 NG objects, 3 views, 3 lights: I07 is held out.
TINY_SIM = [
    "data.sim.categories=[Cube]", "data.sim.good_objects=5", "data.sim.ng_objects=2", "data.sim.views=[0,120,240]",
    "data.sim.illuminations=[I01,I04,I07]", "data.sim.shadow_size=256", "+data.sim.cell.offsamples=0",
    "data.render_processes=1", "data.image_size=64", "data.mask_size=64", "data.batch_size=4", "data.num_workers=0",
    "data.train_illuminations=[I01,I04]", "data.heldout_illuminations=[I07]",
]
LEAK_RUN = [
    *TINY_SIM, "precision=fp32", "trainer.max_steps=2", "logger=none",
    "callbacks.evaluator.bootstrap_samples=0", "callbacks.evaluator.figures=false",
    "+callbacks.reads._target_=read_log.ReadLog",
]
LEAK_MODELS = ("pico", "patchcore", "msflow")
#: One sweep, each model at a tiny size: a test-only config group on the search path (``+leak=<model>``).
LEAK_CONFIGS = {
    "pico": "model: {input_size: 56, photometric: {pretrain_steps: 2}}",  # Stage I pre-trained, then frozen
    "patchcore": "model: {input_size: 56}",
    "msflow": "model: {input_size: null}",  # the data's 64 px
}


@pytest.fixture(scope="module")
def leak_sweep(tmp_path_factory):
    """PiCo (Stage I pre-training on: the retinex stage), PatchCore (memory banks) and MSFlow (standardisation)
    trained two steps (PatchCore: fitted) and tested once, in one sweep; each job's reads.tsv is its log."""
    from conftest import run_cli

    root = tmp_path_factory.mktemp("light_shift")
    (root / "read_log.py").write_text(READ_LOG)
    for model, settings in LEAK_CONFIGS.items():
        path = root / "conf" / "leak" / f"{model}.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(f"# @package _global_\ndefaults:\n  - override /model: {model}\n  - _self_\n{settings}\n")
    done = run_cli("-m", *LEAK_RUN, f"+leak={','.join(LEAK_MODELS)}", f"hydra.searchpath=[file://{root / 'conf'}]",
                   f"paths.root_dir={root}", f"hydra.sweep.dir={root / 'sweep'}", env={"PYTHONPATH": str(root)},
                   timeout=900)
    assert done.returncode == 0, done.stderr[-4000:]
    jobs = {}  # the folder names hold every override (shortened with a hash): find each job by its model
    for overrides in (root / "sweep").glob("*/.hydra/overrides.yaml"):
        model = next(o for o in OmegaConf.load(overrides) if o.startswith("+leak="))
        jobs[model.split("=", 1)[1]] = overrides.parent.parent
    assert sorted(jobs) == sorted(LEAK_MODELS), sorted(jobs)
    return jobs


def _reads(job: Path) -> list[tuple[str, str]]:
    """(loop, path) of every image file opened, the loop being "test" inside the test pass."""
    lines = [line.split("\t", 1) for line in (job / "reads.tsv").read_text().splitlines()]
    return [(phase, path) for phase, path in lines if re.search(r"A\d{3}_I\d{2}\.png$", path)]


@pytest.mark.slow
@pytest.mark.parametrize("model", LEAK_MODELS)
def test_no_held_out_image_is_read_outside_the_test_pass(leak_sweep, model):
    job = leak_sweep[model]
    reads = _reads(job)
    held_out = [(phase, path) for phase, path in reads if path.endswith("_I07.png")]
    leaked = [(phase, path) for phase, path in held_out if phase != "test"]
    assert not leaked, f"{model}: {len(leaked)} held-out image read(s) outside the test pass, e.g. {leaked[:3]}"
    assert held_out, f"{model}: the test pass read no held-out image"
    fitted = [path for phase, path in reads if phase != "test"]
    assert fitted and {Path(p).stem[-3:] for p in fitted} == {"I01", "I04"}, f"{model}: training lights were read"
    if model == "pico":  # the retinex stage was pre-trained (on those reads) before training
        assert "Stage I pretrained" in (job / "__main__.log").read_text()


@pytest.mark.slow
def test_the_single_test_pass_writes_in_distribution_and_shifted_metrics(leak_sweep):
    """Needs the evaluation side of the illumination shift (metrics blocks per light list)."""
    for model, job in leak_sweep.items():
        metrics = json.loads((job / "metrics.json").read_text())
        assert {"in_distribution", "shifted"} <= set(metrics), f"{model}: {sorted(metrics)}"


# -- committed jobs stay reusable and resumable ----------------------------------------------------------------------
def test_a_job_recorded_before_the_split_keys_equals_one_with_them_at_null(tmp_path):
    """``reuse`` and ``resume`` compare stored configs: the keys at their null default compute what a job recorded
    before they existed computed, any other value is a different job."""
    from pico_lab.reuse import find_reusable
    from pico_lab.runs import differing_keys

    old = {"seed": 0, "data": {"root": "x", "illuminations": None}}
    job = tmp_path / "sweep" / "job"
    (job / ".hydra").mkdir(parents=True)
    OmegaConf.save(OmegaConf.create(old), job / ".hydra" / "config.yaml")
    (job / "metrics.json").write_text("{}")
    new = {"seed": 0, "data": {**old["data"], "train_illuminations": None, "heldout_illuminations": None}}
    assert find_reusable(OmegaConf.create(new), [str(tmp_path / "sweep")], []) == job
    assert differing_keys(old, new) == []
    shifted = {**new, "data": {**new["data"], "train_illuminations": ["I01"], "heldout_illuminations": ["I07"]}}
    assert find_reusable(OmegaConf.create(shifted), [str(tmp_path / "sweep")], []) is None
    assert differing_keys(old, shifted) == ["data.heldout_illuminations", "data.train_illuminations"]


def test_committed_sweep_jobs_differ_from_todays_composition_in_no_data_key():
    from pico_lab.runs import differing_keys, recorded_config, task_config

    reference = Path(__file__).resolve().parents[1] / "outputs" / "reference"
    for job, overrides in [
        (reference / "baselines" / "+experiment=baselines,model=pico,seed=0",
         ["+experiment=baselines", "model=pico", "seed=0", "precision=bf16"]),
        (reference / "ablation" / "+ablation=a_bmlp,+experiment=ablation,seed=0",
         ["+experiment=ablation", "+ablation=a_bmlp", "seed=0", "precision=bf16"]),
    ]:
        cfg = compose_config([*overrides, f"hydra.sweep.dir={job.parent}"])
        keys = differing_keys(recorded_config(job), task_config(cfg))
        assert not [k for k in keys if k.startswith("data.")], f"{job.name}: {keys}"
