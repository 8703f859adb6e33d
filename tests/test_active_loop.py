"""The closed loop of Algorithm 1 on recorded data with a real (tiny) trained model.

A small M2AD-layout set is written to ``tmp_path``: striped "plates" at six turntable views under
two lights; on test objects light I02 puts a saturated glare disc on views A000..A120 (a nuisance
the model never saw); defective plates carry a small dark square seen only from A000 (the mask
says so). A toy autoencoder is trained on it by the real ``task=train`` (Lightning), then the
``replay`` environment runs the loop.
"""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf, open_dict

from pico_lab.active.calibration import Calibration, calibrate
from pico_lab.active.cases import Case
from pico_lab.active.env import EnvContext
from pico_lab.active.loop import LoopSettings, decide, run_case
from pico_lab.active.policy import Policy, PolicyContext, Seen
from pico_lab.active.poses import Pose
from pico_lab.active.replay import ReplayEnv
from pico_lab.active.runner import run_policy
from pico_lab.active.scorer import ModelScorer
from pico_lab.configs import compose_config
from pico_lab.data.m2ad import official_split
from pico_lab.models.loading import load_module
from plugins.policies.coverage import CoveragePolicy
from plugins.policies.oracle import OraclePolicy
from plugins.policies.passive import PassivePolicy
from plugins.policies.random_views import RandomPolicy
from plugins.policies.uncertainty_greedy import UncertaintyGreedyPolicy

# Overrides for a short run without logging, progress bar or the costly evaluator parts.
QUIET_RUN = [
    "logger=none",
    "callbacks.evaluator.pixel=false",
    "callbacks.evaluator.figures=false",
    "callbacks.evaluator.bootstrap_samples=0",
    "callbacks.evaluator.per_image=false",
    "~callbacks.progress_bar",
]
SIZE = 64
VIEWS = (0, 60, 120, 180, 240, 300)


def _image(rng_seed: int, view: int, light: str, defect: bool, glare: bool) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(rng_seed)
    yy, xx = np.mgrid[0:SIZE, 0:SIZE] / SIZE
    base = rng.uniform(0.35, 0.6, size=3)
    angle = np.radians(view)
    stripes = np.sin(2 * np.pi * 3 * (xx * np.cos(angle) + yy * np.sin(angle)))
    image = base[None, None] * (1 + 0.25 * stripes[..., None])
    mask = np.zeros((SIZE, SIZE), np.uint8)
    if glare and light == "I02" and view in (0, 60, 120):  # a glare that washes out part of the plate
        image[(xx - 0.5) ** 2 + (yy - 0.35) ** 2 < 0.05] = 1.0
    if defect and view == 0:
        image[40:46, 20:26] = 0.02
        mask[40:46, 20:26] = 255
    return (np.clip(image, 0, 1) * 255).astype(np.uint8), mask


def _write(root, status: str, name: str, seed: int, glare: bool) -> None:
    for view in VIEWS:
        for light in ("I01", "I02"):
            image, mask = _image(seed, view, light, status == "NG", glare)
            folder = root / "Plate" / status / name
            folder.mkdir(parents=True, exist_ok=True)
            cv2.imwrite(str(folder / f"A{view:03d}_{light}.png"), image[..., ::-1])
            if status == "NG":
                (root / "Plate" / "GT" / name).mkdir(parents=True, exist_ok=True)
                cv2.imwrite(str(root / "Plate" / "GT" / name / f"A{view:03d}_mask.png"), mask)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    from pico_lab.tasks.train import train

    root = tmp_path_factory.mktemp("plates")
    data = root / "data"
    names = [f"{i:03d}" for i in range(12)]
    train_names, _ = official_split(names)  # M2AD's split: these objects are training / validation
    for i, name in enumerate(names):
        _write(data, "Good", name, i, glare=name not in train_names)
    for i in range(2):
        _write(data, "NG", f"{100 + i:03d}", 100 + i, glare=True)
    out = root / "run"
    cfg = compose_config(
        [
            "model=toy",
            "data=m2ad",
            f"data.root={data}",
            f"data.image_size={SIZE}",
            f"data.mask_size={SIZE}",
            "data.num_workers=0",
            "data.batch_size=8",
            "data.val_fraction=0.3",
            "trainer.max_epochs=14",  # 12 before the last incomplete batch of an epoch was dropped
            *QUIET_RUN,
            f"paths.output_dir={out}",
            f"paths.root_dir={root}",
        ]
    )
    with open_dict(cfg):
        del cfg["hydra"]  # a run outside the Hydra app: the resolved config must not reference it
    train(cfg)
    module = load_module(out / "checkpoints" / "last.ckpt")
    scorer = ModelScorer(module, SIZE, SIZE)
    config = module.hparams["config"]["data"]
    from hydra.utils import instantiate

    datamodule = instantiate(config, _convert_="all")
    datamodule.setup("validate")
    calibration = calibrate(scorer, datamodule.val_records, 0.9, float(module.image_threshold), 0.99)
    env = ReplayEnv()
    env.setup(EnvContext(data=config))
    goods = sorted(obj for _, obj in env._objects if obj.startswith("Good/"))
    return {
        "scorer": scorer,
        "calibration": calibration,
        "env": env,
        "datamodule": datamodule,
        "goods": goods,
        "data": config,
    }


def _case(obj: str, view: int, light: str, label: int) -> Case:
    return Case(
        f"t-{obj}-{view}-{light}",
        "replay",
        "Plate",
        obj,
        label,
        Pose(view),
        light,
        "test",
        recipe={"illumination": light},
    )


def _settings(trained, **kw) -> LoopSettings:
    cal = trained["calibration"]
    return LoopSettings(kw.pop("tau", cal.tau), cal.threshold, **kw)


def test_decide_follows_the_stated_rules():
    u, s = [0.9, 0.5, 0.7, 0.6], [0.1, 0.2, 0.8, 0.3]
    assert decide(u, s, 3, tau=0.55, threshold=0.25, rule="min_uncertainty") == (0, 1)  # first view with U < tau
    assert decide(u, s, 3, tau=0.1, threshold=0.25, rule="min_uncertainty") == (0, 1)  # lowest U visited
    assert decide(u, s, 3, tau=0.1, threshold=0.25, rule="max_score") == (1, 2)  # highest score visited
    assert decide(u, s, 0, tau=0.1, threshold=0.25, rule="max_score") == (0, 0)  # budget 0: the first view
    assert decide(u, s, 1, tau=0.1, threshold=0.15, rule="max_score") == (1, 1)
    with pytest.raises(ValueError, match="rule"):
        decide(u, s, 3, 0.1, 0.25, "vote")


def test_calibration_uses_normal_validation_objects_only(trained):
    cal, dm = trained["calibration"], trained["datamodule"]
    test_objects = {f"{r.category}/{r.object}" for r in dm.test_records}
    fit_objects = {f"{r.category}/{r.object}" for r in dm.train_records}
    assert cal.objects and not set(cal.objects) & (test_objects | fit_objects)
    assert cal.num_images == len(dm.val_records) and cal.threshold_source == "checkpoint"
    own = [trained["scorer"](np.ascontiguousarray(cv2.imread(r.path)[..., ::-1])).uncertainty for r in dm.val_records]
    assert cal.tau == pytest.approx(float(np.quantile(own, 0.9)), rel=1e-5)
    assert set(cal.prior) == {"I01", "I02"} and set(cal.prior["I01"]) == {f"A{v:03d}" for v in VIEWS}


def test_a_plainly_visible_defect_is_decided_at_step_zero(trained):
    env, scorer = trained["env"], trained["scorer"]
    policy = UncertaintyGreedyPolicy()
    policy.setup(trained["calibration"])
    result = run_case(env, policy, "uncertainty_greedy", scorer, _case("NG/100", 0, "I01", 1), _settings(trained))
    first = result.steps[0]
    assert first.defect_pixels == 36
    assert first.uncertainty < trained["calibration"].tau  # a familiar view ...
    assert first.score > trained["calibration"].threshold  # ... with plain defect evidence
    assert result.stop == "tau" and result.moves == 0 and env.log == [("observe", Pose(0.0))]
    assert all(d == 1 for d in result.decisions["min_uncertainty"]) and result.correct("max_score")[0] == 1


@pytest.mark.parametrize("rule", ["min_uncertainty", "max_score"])
def test_a_case_that_exhausts_its_moves_follows_the_stated_rule(trained, rule):
    env, scorer, cal = trained["env"], trained["scorer"], trained["calibration"]
    settings = _settings(trained, tau=-math.inf, rule=rule)  # no view is ever familiar enough
    result = run_case(env, CoveragePolicy(), "coverage", scorer, _case("NG/101", 60, "I02", 1), settings)
    assert result.stop == "budget" and result.moves == 3
    u = [s.uncertainty for s in result.steps]
    s = [s.score for s in result.steps]
    chosen = int(np.argmin(u)) if rule == "min_uncertainty" else int(np.argmax(s))
    assert result.decided_at[rule][3] == chosen
    assert result.decisions[rule][3] == int(s[chosen] > cal.threshold)
    assert result.decided_at[rule][0] == 0  # with no move allowed the first view decides
    assert [p for kind, p in env.log] == [Pose.from_dict(st.pose) for st in result.steps]  # one capture per view


class _Spy(Policy):
    """Records what the wrapped policy is shown; delegates the choice."""

    def __init__(self, inner: Policy) -> None:
        super().__init__()
        self.inner, self.shown = inner, []
        self.peeks, self.upper_bound = inner.peeks, inner.upper_bound

    def setup(self, calibration):
        super().setup(calibration)
        self.inner.setup(calibration)

    def reset(self, context, rng):
        super().reset(context, rng)
        self.inner.reset(context, rng)

    def select(self, history, options, peek=None):
        self.shown.append(tuple(h.pose for h in history))
        return self.inner.select(history, options, peek)


@pytest.mark.parametrize("policy", [PassivePolicy, RandomPolicy, CoveragePolicy, UncertaintyGreedyPolicy, OraclePolicy])
def test_a_policy_never_sees_an_observation_it_has_not_moved_to(trained, policy):
    env, scorer = trained["env"], trained["scorer"]
    spy = _Spy(policy())
    spy.setup(trained["calibration"])
    settings = _settings(trained, tau=-math.inf)
    for case in (_case(trained["goods"][0], 0, "I02", 0), _case("NG/101", 120, "I02", 1)):
        spy.shown.clear()
        result = run_case(env, spy, policy.__name__, scorer, case, settings)
        visited = [Pose.from_dict(s.pose) for s in result.steps]
        observed = [p for kind, p in env.log if kind == "observe"]
        peeked = [p for kind, p in env.log if kind == "peek"]
        assert observed == visited  # every captured view is one the arm moved to (or started at)
        for k, shown in enumerate(spy.shown):
            assert list(shown) == visited[: k + 1]  # the policy is told only about visited views
        if policy is OraclePolicy:
            assert peeked and result.peeks == len(set(peeked))
        else:
            assert not peeked and result.peeks == 0


class _Rogue(Policy):
    def select(self, history, options, peek=None):
        return Pose(7.0)


def test_a_policy_outside_the_candidates_is_a_recorded_failure_and_the_run_goes_on(trained):
    env, scorer = trained["env"], trained["scorer"]
    cases = [_case(trained["goods"][0], 0, "I02", 0), _case(trained["goods"][1], 0, "I02", 0)]
    results, _ = run_policy(env, _Rogue(), "rogue", scorer, cases, _settings(trained, tau=-math.inf), seed=0)
    assert len(results) == 2 and all("not among the" in r.failure for r in results)
    assert all(r.stop == "failure" and not r.decisions for r in results)
    results, _ = run_policy(env, RandomPolicy(), "random", scorer, cases, _settings(trained), seed=0)
    assert all(r.failure is None and len(r.decisions["max_score"]) == 4 for r in results)


def test_replay_hard_cases_come_from_ground_truth_and_are_balanced(trained):
    env = ReplayEnv(illuminations=["I02"], criteria={"visible_pixels": 30, "hidden_pixels": 10})
    env.setup(EnvContext(data=trained["data"]))
    cases, stats = env.generate_cases(4, seed=0)
    again, _ = env.generate_cases(4, seed=0)
    assert [c.to_dict() for c in cases] == [c.to_dict() for c in again]  # fixed by the seed
    assert [c.label for c in cases] == [1, 0, 1, 0]
    for case in cases:
        start = case.truth["start"]
        assert case.object.split("/")[0] in {"Good", "NG"} and case.rig == "I02"
        if case.label:  # the starting view hides the defect, another view shows it
            assert case.reason == "occluded" and start["defect_pixels"] == 0 and case.truth["visible_poses"] == ["0"]
        else:
            assert case.reason == "glare" and start["object_glare"] >= 0.03 and case.initial_pose.angle_deg <= 120


def test_replay_short_of_cases_gives_the_balanced_part_it_can_make(trained):
    from pico_lab.active.env import TooFewCases
    from pico_lab.active.runner import prepare_cases

    env = ReplayEnv(illuminations=["I02"], criteria={"visible_pixels": 30, "hidden_pixels": 10})
    env.setup(EnvContext(data=trained["data"]))
    with pytest.raises(TooFewCases) as short:
        env.generate_cases(200, seed=0)
    found = {label: len(cases) for label, cases in short.value.found.items()}
    assert 0 < min(found.values()) < 100 and short.value.wanted == {1: 100, 0: 100}
    cases, payload = prepare_cases(env, 200, 0, None)
    assert len(cases) == 2 * min(found.values()) and [c.label for c in cases[:2]] == [1, 0]
    assert payload["generator_stats"]["short"].startswith(f"{len(cases)} of 200 requested cases")
    exact, _ = env.generate_cases(len(cases), seed=0)  # the cases a smaller request makes
    assert [c.to_dict() for c in exact] == [c.to_dict() for c in cases]


def test_a_baseline_checkpoint_gives_passive_rows(trained, tmp_path):
    """RD++ fitted for 2 steps by task=train, loaded as ``active.passive_models.rdpp`` would be: it
    scores every case's starting view with its own preprocessing and validation threshold."""
    from pico_lab.active.report import write_report
    from pico_lab.tasks.active import _load, _scorer
    from pico_lab.tasks.train import train

    cfg = compose_config(
        [
            "model=rdpp",
            "data=m2ad",
            f"data.root={trained['data']['root']}",
            "data.image_size=64",
            "data.mask_size=64",
            "data.num_workers=0",
            "data.batch_size=4",
            "data.val_fraction=0.3",
            "trainer.max_steps=2",
            "trainer.max_epochs=-1",
            "trainer.limit_test_batches=1",
            "trainer.precision=32-true",
            *QUIET_RUN,
            f"paths.output_dir={tmp_path / 'rdpp'}",
            f"paths.root_dir={tmp_path}",
        ]
    )
    with open_dict(cfg):
        del cfg["hydra"]
    train(cfg)
    module = _load(str(tmp_path / "rdpp" / "checkpoints" / "last.ckpt"), None)
    assert type(module.model).__name__ == "RDPP" and math.isfinite(float(module.image_threshold))
    other = _scorer(module, OmegaConf.create({"autocast": "auto", "batch_size": 4}))  # as active.* sets them
    cases = [_case(trained["goods"][0], 0, "I02", 0), _case("NG/101", 120, "I02", 1)]
    results, extra = run_policy(
        trained["env"],
        PassivePolicy(),
        "passive",
        trained["scorer"],
        cases,
        _settings(trained),
        seed=0,
        passive_scorers={"rdpp": (other, float(module.image_threshold))},
    )
    assert other.calls == len(cases) and len(extra["rdpp"]) == len(cases) and set(extra["rdpp"]) <= {0, 1}
    calibration = trained["calibration"].to_dict()
    runs, more = {"replay": {"passive": results}}, {"replay": extra}
    metrics = write_report(tmp_path, runs, more, calibration, 3, "max_score", 0)
    row = next(r for r in metrics["rows"] if r["policy"] == "passive (rdpp)")
    assert row["n"] == len(cases) and row["acc@0"] == sum(extra["rdpp"]) / len(cases)


def _context(rig: str = "I07") -> PolicyContext:
    return PolicyContext("Plate", rig, Pose(0.0), tuple(Pose(a) for a in range(0, 360, 30)))


def test_uncertainty_greedy_expects_the_validation_prior_updated_by_what_it_has_seen():
    prior = {"I07": {"A000": 1.0, "A060": 0.2, "A120": 0.6, "A180": 0.3, "A240": 0.9, "A300": 0.8}}
    policy = UncertaintyGreedyPolicy(length_scale_deg=45.0, prior_strength=1.0)
    policy.setup(Calibration(0.1, 0.9, 0.5, "test", 0.99, "val", 6, prior=prior))
    policy.reset(_context(), np.random.default_rng(0))
    assert policy.prior(Pose(30.0)) == pytest.approx(0.6)  # interpolated between A000 and A060
    options = [Pose(a) for a in range(30, 360, 30)]
    start = [Seen(Pose(0.0), 1.0, 0.1)]  # exactly as expected: no correction
    assert policy.select(start, options) == Pose(60.0)
    surprised = [*start, Seen(Pose(60.0), 5.0, 0.1)]  # far worse than expected there: avoid its neighbourhood
    assert policy.select(surprised, [p for p in options if p != Pose(60.0)]) == Pose(180.0)
    policy.reset(_context("I01+I07"), np.random.default_rng(0))  # no prior for a combination: its known part
    assert policy.prior(Pose(60.0)) == pytest.approx(0.2)


def test_coverage_moves_to_the_pose_farthest_from_everything_seen():
    policy = CoveragePolicy()
    options = [Pose(a) for a in range(30, 360, 30)]
    assert policy.select([Seen(Pose(0.0), 1, 0)], options) == Pose(180.0)
    seen = [Seen(Pose(0.0), 1, 0), Seen(Pose(180.0), 1, 0)]
    assert policy.select(seen, [p for p in options if p != Pose(180.0)]) in (Pose(90.0), Pose(270.0))
