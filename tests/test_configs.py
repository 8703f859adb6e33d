"""Every config group option composes and instantiates; configs and registry agree."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch
from hydra.utils import get_object, instantiate
from omegaconf import OmegaConf

from pico_lab import CONF_DIR, registry
from pico_lab.configs import compose_config, config_targets, group_options, load_option

# Groups the primary config selects (``group=option``) vs. groups only referenced by other configs
# (composed into a probe slot with ``+group@probe=option``).
PRIMARY_GROUPS = ("data", "model", "protocol", "trainer", "logger", "callbacks")
PLUGIN_GROUPS = tuple(g for groups in registry.CONFIG_GROUPS.values() for g in groups)


@pytest.fixture(autouse=True)
def no_weight_init(monkeypatch):
    """Building is what these tests check, not the random init values of the models' trainable parts (the
    truncated-normal init of PiCo's decoders takes seconds per model on a 2-core CPU; the models' own tests keep it)."""
    monkeypatch.setattr(torch.nn.init, "trunc_normal_", lambda tensor, *args, **kwargs: tensor)


def _all_groups() -> list[str]:
    return sorted(str(p.relative_to(CONF_DIR)) for p in CONF_DIR.rglob("*") if p.is_dir() and any(p.glob("*.yaml")))


def _options(groups):
    return [(g, o) for g in groups for o in group_options(g)]


def _compose(overrides, tmp_path: Path):
    return compose_config([*overrides, f"paths.output_dir={tmp_path}", f"paths.root_dir={tmp_path}"])


def _instantiate_node(node):
    """Instantiate a node that is either a ``_target_`` config or a dict of them.

    Options that need a user's file (``path: ???``, e.g. official checkpoints) cannot be built here:
    for them the ``_target_`` must still resolve; their own tests check the clear error.
    """
    if node is None:
        return None
    missing = OmegaConf.missing_keys(node)
    if missing:
        assert all(k.endswith(("path", "arch", "layers")) for k in missing), f"mandatory values {missing}"
        return get_object(node._target_)
    if "_target_" in node:
        return instantiate(node, _convert_="all")
    return {k: _instantiate_node(v) for k, v in node.items() if v is not None}


@pytest.mark.parametrize("group,option", _options(PRIMARY_GROUPS))
def test_primary_group_option_composes_and_instantiates(group, option, tmp_path):
    extra = []
    if option.startswith("anomalib_"):  # the side-by-side adapters: optional extra `bench`
        pytest.importorskip("anomalib")
        extra = ["data.categories=[Cube]"] if option == "anomalib_patchcore" else []  # one model per class
    cfg = _compose([f"{group}={option}", *extra], tmp_path)
    if group == "trainer" and cfg.trainer.accelerator == "gpu" and not torch.cuda.is_available():
        cfg.trainer.accelerator = "cpu"  # no GPU here: every other argument is still checked
    if group == "data" and cfg.data.get("root") and not getattr(get_object(cfg.data._target_), "creates_root", True):
        Path(cfg.data.root).mkdir(parents=True, exist_ok=True)  # a reader's root must exist (checked at construction)
    if group == "protocol":  # a global config: it sets the optimiser and scheduler partials
        assert cfg.protocol_name == option and instantiate(cfg.optimizer) is not None
        return
    assert _instantiate_node(cfg[group]) is not None or group == "logger"


@pytest.mark.parametrize("group,option", _options(g for g in PLUGIN_GROUPS if g not in PRIMARY_GROUPS))
def test_plugin_group_option_composes_and_instantiates(group, option, tmp_path):
    cfg = _compose([f"+{group}@probe={option}"], tmp_path)
    assert _instantiate_node(cfg.probe) is not None


@pytest.mark.parametrize("option", group_options("ablation"))
def test_ablation_variant_composes_with_pico_and_instantiates(option, tmp_path):
    cfg = _compose(["model=pico", f"+ablation={option}"], tmp_path)
    assert cfg.ablation_variant == option
    assert _instantiate_node(cfg.model) is not None


@pytest.mark.parametrize("model", group_options("model"))
def test_official_protocol_exists_for_every_model(model, tmp_path):
    if model.startswith("anomalib_"):
        pytest.importorskip("anomalib")
    cfg = _compose([f"model={model}", "protocol=official"], tmp_path)
    assert cfg.protocol_name == "official"
    instantiate(cfg.optimizer)


@pytest.mark.parametrize("option", group_options("experiment"))
def test_experiment_composes(option, tmp_path):
    cfg = _compose([f"+experiment={option}"], tmp_path)
    OmegaConf.resolve(cfg)
    assert cfg.experiment_name


def test_every_group_directory_is_known():
    known = set(PLUGIN_GROUPS) | set(PRIMARY_GROUPS) | {"paths", "hydra", "experiment", "ablation", "hparams_search",
                                                         "schedule", "precision", "method"}
    # precision: tests/test_precision.py; method: tests/test_light_shift_data.py
    unexpected = [g for g in _all_groups() if g not in known and g.split("/")[0] not in known]
    assert not unexpected, f"config groups nobody tests: {unexpected}"


def test_every_plugin_has_a_config_and_every_config_a_plugin():
    targets = config_targets()
    missing = [
        f"{e.kind}:{e.name} ({e.target})"
        for e in registry.entries()
        if e.kind in registry.PLUGIN_KINDS and e.target not in targets
    ]
    assert not missing, f"registered plugins without a config: {missing}"
    for kind, groups in registry.CONFIG_GROUPS.items():
        for group in groups:
            for option in group_options(group):
                target = load_option(group, option).get("_target_")
                entry = registry.find_target(target) if target else None
                assert entry is not None, f"{group}/{option}.yaml targets {target!r}, which is not a registered plugin"
                assert entry.kind == kind, f"{group}/{option}.yaml targets a {entry.kind} plugin, expected a {kind}"


@pytest.mark.parametrize("option", group_options("schedule"))
def test_schedule_option_replaces_the_protocol_schedule(option, tmp_path):
    cfg = _compose(["model=dinomaly", f"+schedule={option}"], tmp_path)
    scheduler = instantiate(cfg.scheduler)
    import torch

    optimizer = torch.optim.SGD([torch.nn.Parameter(torch.zeros(1))], lr=1.0)
    assert scheduler(optimizer, total_steps=100, **({"stop_step": 100} if option == "wsd" else {})) is not None
