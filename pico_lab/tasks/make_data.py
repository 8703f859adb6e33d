"""``task=make_data``: render the PiCo-Sim data set of ``data=pico_sim`` (or finish / reuse it).

    python -m pico_lab task=make_data data=pico_sim                 # the small set
    python -m pico_lab task=make_data data=pico_sim data/sim=full   # M2AD-like size (hours)
    python -m pico_lab task=make_data data.render_processes=4        # processes (default auto: one per core)

The set lands in ``${paths.data_dir}/pico_sim_<name>_<confighash>/`` (M2AD layout, manifest,
contact sheets); the run directory gets ``make_data.json`` with the location and the timing.
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

from omegaconf import DictConfig, OmegaConf

from pico_lab.registry import register
from pico_lab.tasks.common import ConfigError, output_dir

log = logging.getLogger(__name__)


@register("task", "make_data")
def make_data(cfg: DictConfig) -> dict:
    """Render, resume or reuse the configured PiCo-Sim set; returns a summary."""
    from pico_lab.data.pico_sim import PicoSimDataModule
    from pico_lab.sim.dataset import RenderProgress, SimDatasetConfig, generate, render_processes

    target = cfg.data.get("_target_")
    wanted = f"{PicoSimDataModule.__module__}.{PicoSimDataModule.__qualname__}"
    if target != wanted:
        raise ConfigError(f"task=make_data renders PiCo-Sim: use data=pico_sim (data._target_ is {target})")
    try:
        sim = SimDatasetConfig.from_dict(OmegaConf.to_container(cfg.data.sim, resolve=True))
    except (ValueError, KeyError) as err:
        raise ConfigError(str(err)) from err
    root = Path(cfg.data.data_dir) / sim.directory_name()
    total = len(sim.categories) * (sim.good_objects + sim.ng_objects)
    per_object = len(sim.views) * len(sim.illuminations)
    start = time.perf_counter()
    print(f"PiCo-Sim {sim.name!r}: {total} objects, {total * per_object} images -> {root}", flush=True)
    progress = RenderProgress(sim, root)  # log lines: objects done / total, objects/s, ETA
    processes = render_processes(cfg.data.get("render_processes", "auto"))  # auto: one per core
    manifest = generate(sim, root, on_object=progress, processes=processes)
    seconds = time.perf_counter() - start
    rendered = progress.done - progress.start_done
    summary = {
        "root": str(root),
        "config_hash": manifest["config_hash"],
        "num_images": manifest["num_images"],
        "objects_rendered": rendered,
        "seconds": round(seconds, 1),
        "images_per_second": round(rendered * per_object / seconds, 1) if rendered else None,
        "render_processes": min(processes, rendered) if rendered else 0,
        "contact_sheets": sorted(str(p) for p in (root / "_contact_sheets").glob("*.png")),
    }
    out = output_dir(cfg)
    out.mkdir(parents=True, exist_ok=True)
    (out / "make_data.json").write_text(json.dumps(summary, indent=2))
    state = "rendered" if rendered else "already complete (cached)"
    print(f"PiCo-Sim set {state}: {summary['num_images']} images in {root} ({seconds:.1f} s)")
    return summary
