"""Suite ``active``: seconds per closed-loop case and per move on the sim arm.

Every case runs the full budget (tau = -inf, so the loop never stops early): reset (object, defect,
light, grasp), 4 observations and 3 physics moves chosen by ``uncertainty_greedy``. Per move the
wall time splits into IK (mink), physics (``drive_to``), rendering and model inference; the
simulated settle time and the final orientation error are reported too. The model is PiCo at
224 px (the run's precision) — ``bench.active_ckpt=PATH`` uses a trained checkpoint, otherwise the
untrained default model (the same network, so the same cost). Also: hard-case generation cost
per surveyed object, and the projected wall time of a 200-case evaluation of one policy.
"""

from __future__ import annotations

import math
import time

import numpy as np
from omegaconf import DictConfig

from pico_lab.bench import run_precision
from pico_lab.registry import register


def _module(cfg: DictConfig):
    import torch
    from hydra.utils import instantiate

    from pico_lab.configs import compose_config
    from pico_lab.models.loading import load_module
    from pico_lab.models.module import AnomalyModule

    if cfg.bench.get("active_ckpt"):
        return load_module(cfg.bench.active_ckpt), "checkpoint"
    composed = compose_config(
        [
            f"precision={run_precision(cfg)}",
            "model=pico",
            "data=pico_sim",
            "data.image_size=224",
            f"paths.output_dir={cfg.paths.output_dir}",
            f"paths.cache_dir={cfg.paths.cache_dir}",
        ]
    )
    model = instantiate(composed.model, _convert_="all")
    return AnomalyModule(model=model, optimizer=torch.optim.AdamW).eval(), "untrained pico (same cost)"


@register("bench", "active")
def active_throughput(cfg: DictConfig) -> list[dict]:
    from pico_lab.active.calibration import Calibration
    from pico_lab.active.cases import Case
    from pico_lab.active.env import EnvContext
    from pico_lab.active.loop import LoopSettings, run_case
    from pico_lab.active.poses import Pose
    from pico_lab.active.scorer import ModelScorer
    from pico_lab.sim.dataset import SimDatasetConfig
    from plugins.envs.sim_arm import SimArmEnv
    from plugins.policies.uncertainty_greedy import UncertaintyGreedyPolicy

    n_cases = int(cfg.bench.active_cases)
    categories = list(cfg.bench.get("active_categories", ["Car", "Cube", "Ring"]))
    module, source = _module(cfg)
    scorer = ModelScorer(module, 224, 256, run_precision(cfg))
    inference: list[float] = []
    score = scorer.score

    def timed(images, categories=None, foregrounds=None):
        start = time.perf_counter()
        out = score(images, categories, foregrounds)
        inference.append((time.perf_counter() - start) / len(images))
        return out

    scorer.score = timed
    sim = SimDatasetConfig(categories=tuple(categories))
    env = SimArmEnv()
    env.setup(EnvContext(data={"sim": sim.to_dict()}))
    policy = UncertaintyGreedyPolicy()  # the paper's loop; tau -inf: every case makes all its moves
    policy.setup(Calibration({"eq7": -math.inf, "map": -math.inf}, 0.9, 0.05, 0, []))
    settings = LoopSettings({"eq7": -math.inf, "map": -math.inf}, (0.0,) * 4, 3)
    cases = [
        Case(
            f"bench-{k}",
            "sim_arm",
            categories[k % len(categories)],
            f"{status}/{k:04d}",
            int(status == "NG"),
            Pose(30.0 * k),
            "I07" if k % 2 else "I04",
            "bench",
            recipe={"status": status, "index": k, "seed": 0},
        )
        for k, status in zip(range(n_cases), ["NG", "Good"] * n_cases)
    ]
    try:
        for category in categories:  # build every cell (compile, gripper, renderer) before timing
            env._station(category)
        run_case(env, policy, "warm-up", scorer, cases[0], settings)
        inference.clear()
        results = [run_case(env, policy, "uncertainty_greedy", scorer, case, settings) for case in cases]
        start = time.perf_counter()
        _, stats = env.generate_cases(2, seed=int(cfg.seed))
        survey = (time.perf_counter() - start) / max(stats["surveyed"], 1)
    finally:
        env.close()
    failed = [r.failure for r in results if r.failure]
    if failed:
        raise RuntimeError(f"active bench: {len(failed)} case(s) failed: {failed[:2]}")
    moves = [s.move for r in results for s in r.steps if s.move]
    per_case = float(np.mean([r.seconds for r in results]))
    per_move = float(np.mean([s.seconds for r in results for s in r.steps if s.move]))

    def ms(key):
        return round(1e3 * float(np.mean([m["timings"].get(key, 0.0) for m in moves])), 1)

    context = {
        "cases": len(results),
        "moves": len(moves),
        "model": source,
        "image_px": sim.image_size,
        "shadow_map": sim.shadow_size,
    }
    rows = [
        {"name": "sim_arm: seconds per case (reset + 4 views + 3 moves)", "value": round(per_case, 3), "unit": "s"},
        {
            "name": "sim_arm: seconds per move (IK + physics + render + inference)",
            "value": round(per_move, 3),
            "unit": "s",
        },
        {"name": "  IK (mink) per move", "value": ms("ik"), "unit": "ms"},
        {"name": "  physics (drive_to) per move", "value": ms("physics"), "unit": "ms"},
        {"name": "  render per observation", "value": ms("observe"), "unit": "ms"},
        {"name": "  inference per observation", "value": round(1e3 * float(np.mean(inference)), 1), "unit": "ms"},
        {
            "name": "simulated settle time per move",
            "value": round(float(np.mean([m["settle_seconds"] for m in moves])), 3),
            "unit": "s (sim)",
        },
        {
            "name": "final orientation error (max over moves)",
            "value": round(float(np.max([m["orientation_error_deg"] for m in moves])), 3),
            "unit": "deg",
        },
        {"name": "hard-case generation per surveyed object", "value": round(survey, 2), "unit": "s"},
        {
            "name": "projected 200-case run of one policy",
            "value": round(200 * per_case / 60, 1),
            "unit": "min (target <= 10)",
        },
    ]
    return [{"suite": "active", **row, **context} for row in rows]
