"""No ground truth reaches a policy, tau, a threshold, the map U's reduction or a stop rule on the sim arm.

A tiny real ``sim_arm`` set (MuJoCo cell, mink IK, physics moves; one class, 96 px renders, the three capture
views as poses) — one defective and one normal test object, four normal calibration objects — is run through the task's
own calibration-and-run (:func:`pico_lab.active.experiment.calibrate_and_run`) twice: once as made, once with every
piece of truth the environment holds corrupted (test labels flipped, reasons / kinds / per-pose truth
scrambled, the calibration starts' glare and shadow shares swapped between hard and clean, every defect mask
replaced by noise). The detector is a fixed, training-free map of the image, so the two runs see the same
images and only the truth differs: every policy's visited views, U values, scores, stops, decisions, tau, the
prior, the thresholds and the reduction must be the same; only the scored outcome may change. Policies that
peek (the oracle) are left out: reading the truth of candidate poses is their privilege (an upper bound). The
reduction is set to ``auto``, the value whose former rule read the calibration objects' glare / shadow truth.

The test objects are built by hand (object seed, light, starting pose), not by the hard-case generator, so
the test does not depend on how hard cases are picked; their truth is what the environment's masks show.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import torch

from pico_lab import registry
from pico_lab.active.cases import Case
from pico_lab.active.env import EnvContext, EnvError
from pico_lab.active.experiment import calibrate_and_run, instantiate_plugins
from pico_lab.active.poses import Pose
from pico_lab.active.scorer import ModelScorer
from pico_lab.configs import compose_config
from pico_lab.sim.dataset import SimDatasetConfig
from plugins.envs.sim_arm import SimArmEnv

registry.discover()  # every plugin imported now: importing torchvision (triton) after an EGL context crashes

# One class, three capture views, a cheap render (as tests/test_active_arm.py); the cell and physics are the defaults.
# The calibration lights: the glare rig and a training one, so that both hard and clean normal starts are among
# them (the former reduction rule ranked ``mean`` against ``top`` by how well each told them apart).
CALIBRATION_RIGS = ["X01", "I07"]
SIM = SimDatasetConfig(categories=("Cube",), image_size=96, shadow_size=256, views=(0, 120, 240),
                       illuminations=("I04", "I07"), cell={"offsamples": 0}).to_dict()


class _Detector:
    """A fixed, training-free detector: the anomaly map is each pixel's squared luma distance from mid-grey
    (glare and shadow both look anomalous), the score its top 1 %, the Eq. 7 U its mean."""

    def predict(self, batch: dict) -> dict:
        x = batch["image"].float()
        luma = 0.299 * x[:, 0] + 0.587 * x[:, 1] + 0.114 * x[:, 2]
        amap = ((luma - 0.5) ** 2)[:, None]
        flat = amap.flatten(1)
        top = flat.topk(max(1, flat.shape[1] // 100), dim=1).values
        return {"anomaly_map": amap, "uncertainty": flat.mean(1), "pred_score": top.mean(1)}


class _Module(torch.nn.Module):
    def __init__(self) -> None:
        super().__init__()
        self.model = _Detector()


def _test_case(env: SimArmEnv, status: str, rig: str, start: Pose) -> Case:
    """A new object of the case seed namespace at ``start`` under ``rig``; its truth from the env's own masks
    at every reachable candidate pose (peeked: the arm is placed, not moved)."""
    label = int(status == "NG")
    case = Case(f"sim_arm-{status}", env.name, "Cube", f"{status}/0000", label, start, rig,
                "occluded" if label else "glare", recipe={"status": status, "index": 0, "seed": 0},
                kind="hidden" if label else "nuisance")
    env.reset(case)
    poses = {}
    for pose in env.candidates():
        try:
            poses[pose.key] = {"defect_pixels": int(env.peek(pose).mask.sum())}
        except EnvError:
            continue
    visible = [k for k, v in poses.items() if v["defect_pixels"]]
    return dataclasses.replace(case, truth={"start": poses[start.key], "poses": poses, "visible_poses": visible})


@pytest.fixture(scope="module")
def cell():
    env = SimArmEnv(per_gap=0, surface_points=300, rigs=["X01", "X02"])  # the capture views as poses; glare, shadow
    env.setup(EnvContext(data={"sim": SIM}))
    cases = [_test_case(env, "NG", "X01", Pose(120.0)), _test_case(env, "Good", "X02", Pose(0.0))]
    calibration_cases, _ = env.calibration_cases(4, seed=1, rigs=CALIBRATION_RIGS)
    yield env, cases, calibration_cases
    env.close()


def _scrambled(truth: dict, rng: np.random.Generator) -> dict:
    """Per-pose truth with every number replaced and the visible poses drawn at random."""
    poses = {key: {k: float(rng.uniform(0, 1000)) for k in stats} for key, stats in (truth.get("poses") or {}).items()}
    keys = sorted(poses)
    start = {k: float(rng.uniform(0, 1000)) for k in truth.get("start") or {}}
    return {"start": start, "poses": poses, "visible_poses": list(rng.choice(keys, size=len(keys) // 2))}


def _inverted_nuisance(truth: dict, criteria) -> dict:
    """The calibration start's glare / shadow shares swapped between clean and hard (what the former
    reduction rule read)."""
    start = dict(truth["start"])
    hard = (start.get("object_glare", 0.0) >= criteria.object_glare_fraction
            or start.get("object_shadow", 0.0) >= criteria.object_shadow_fraction)
    start["object_glare"], start["object_shadow"] = (0.0, 0.0) if hard else (1.0, 1.0)
    return {**truth, "start": start}


def _run(env, cases, calibration_cases):
    cfg = compose_config(["+experiment=active", "active.uncertainty.reduction=auto"])  # the value that read truth
    scorer = ModelScorer(_Module(), 96, 96, "fp32", 16, str(cfg.active.uncertainty.reduction))
    policies = {name: policy for name, policy in instantiate_plugins(cfg.active.policies, "policy").items()
                if not policy.peeks}  # the oracle reads the truth of candidate poses: its privilege
    run = calibrate_and_run(env, policies, scorer, {}, calibration_cases, cases, cfg.active, cfg, None)
    return run.calibration, run.results


def _move(report: dict | None) -> dict | None:
    """A move's outcome without its wall times; the IK's warm start leaves ~1e-10 in the final errors."""
    if report is None:
        return None
    return {k: round(v, 6) if isinstance(v, float) else v for k, v in report.items() if k != "timings"}


def _actions(results: dict) -> dict:
    """What a policy did and decided, without the truth-derived fields (label, reason, kind, defect pixels)."""
    return {
        name: [
            {
                "steps": [(s.pose, s.uncertainty, s.uncertainties, s.score, s.raw_score, s.coverage, _move(s.move))
                          for s in r.steps],
                "stop": r.stop, "failure": r.failure, "statistics": r.statistics, "decisions": r.decisions,
                "decided_at": r.decided_at, "failed": [_move(m) for m in r.failed_moves],
            }
            for r in rows
        ]
        for name, rows in results.items()
    }


@pytest.mark.slow
def test_corrupted_truth_changes_no_view_u_threshold_or_stop_on_the_sim_arm(cell, monkeypatch):
    env, cases, calibration_cases = cell
    assert sorted(c.label for c in cases) == [0, 1] and all(c.label == 0 for c in calibration_cases)
    hard = [c for c in calibration_cases if _inverted_nuisance(c.truth, env.criteria)["start"]["object_glare"] == 0]
    assert 0 < len(hard) < len(calibration_cases), "the calibration starts must hold clean and hard views"
    calibration, results = _run(env, cases, calibration_cases)

    rng = np.random.default_rng(7)
    noisy_cases = [dataclasses.replace(c, label=1 - c.label, reason="nonsense", kind="nonsense",
                                       truth=_scrambled(c.truth, rng)) for c in cases]
    noisy_calibration = [dataclasses.replace(c, reason="nonsense", truth=_inverted_nuisance(c.truth, env.criteria))
                         for c in calibration_cases]  # labels stay 0: the calibration set is known normal
    masks = env._masks

    def noisy_masks(station):
        _, foreground = masks(station)  # the silhouette is public (background subtraction in a real cell)
        return rng.uniform(size=foreground.shape) > 0.5, foreground

    monkeypatch.setattr(env, "_masks", noisy_masks)
    noisy_calibration_result, noisy_results = _run(env, noisy_cases, noisy_calibration)

    assert noisy_calibration_result.to_dict() == calibration.to_dict()  # tau, prior, thresholds, reduction
    assert _actions(noisy_results) == _actions(results)
    assert set(results) >= {"passive", "paper", "paper_map", "evidence_seeking", "random", "coverage"}
    assert any(r.moves for rows in results.values() for r in rows)  # the policies did move
    for name in results:  # only the scored outcome differs: every test label was flipped
        assert [[1 - c for c in r.correct()] for r in results[name]] == [r.correct() for r in noisy_results[name]]
    defective = [r for rows in noisy_results.values() for r in rows if r.label]
    assert defective and all(math.isfinite(r.steps[0].uncertainty) for r in defective)
    assert any(s.defect_pixels for r in defective for s in r.steps)  # the noisy masks reached the records
