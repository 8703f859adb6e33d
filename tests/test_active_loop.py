"""The closed loop of Algorithm 1 on recorded data with a real (tiny) trained model.

A small M2AD-layout set is written to ``tmp_path``: striped "plates" at six turntable views under
two lights; on test objects light I02 puts a saturated glare disc on views A000..A120 (a nuisance
the model never saw); defective plates carry a small dark square seen only from A000 (the mask
says so). A toy autoencoder is trained on it by the real ``task=train`` (Lightning), then the
``replay`` environment runs the loop.
"""

from __future__ import annotations

import dataclasses
import math

import cv2
import numpy as np
import pytest
from omegaconf import OmegaConf, open_dict

from pico_lab.active.calibration import Calibration, decision_thresholds, start_calibration
from pico_lab.active.cases import Case
from pico_lab.active.env import EnvContext
from pico_lab.active.loop import LoopSettings, decide, run_case
from pico_lab.active.policy import Policy, PolicyContext, Seen
from pico_lab.active.poses import Pose
from pico_lab.active.prescan import prescan_case
from pico_lab.active.runner import run_policy
from pico_lab.active.score_reference import ScoreReference
from pico_lab.active.scorer import ModelScorer
from pico_lab.configs import compose_config
from pico_lab.data.m2ad import official_split
from pico_lab.models.loading import load_module
from plugins.envs.replay import ReplayEnv
from plugins.policies.coverage import CoveragePolicy
from plugins.policies.evidence_seeking import EvidenceSeekingPolicy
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
    env = ReplayEnv()
    env.setup(EnvContext(data=config, validation=list(datamodule.val_records)))
    calibration_cases, _ = env.calibration_cases(200, seed=1, rigs=None)
    unbounded = LoopSettings({}, (math.inf,) * 4)
    starts, _ = run_policy(env, PassivePolicy(), "passive", scorer, calibration_cases, unbounded, seed=0)
    calibration = start_calibration(starts, 0.9, 0.05, ["I01", "I02"])
    goods = sorted(obj for _, obj in env._objects if obj.startswith("Good/"))
    return {
        "scorer": scorer,
        "calibration": calibration,
        "calibration_cases": calibration_cases,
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


def _thresholds(trained, policy: Policy, name: str = "policy") -> tuple[float, ...]:
    """The policy's thresholds per budget from its own normal calibration trajectories (5 % FPR)."""
    cal = trained["calibration"]
    policy.setup(cal)
    normal, _ = run_policy(trained["env"], policy, name, trained["scorer"], trained["calibration_cases"],
                           LoopSettings(cal.tau, (math.inf,) * 4), seed=0)
    return tuple(decision_thresholds(normal, 3, 0.05))


def _settings(trained, tau: float | None = None, thresholds=None, **kw) -> LoopSettings:
    cal = trained["calibration"]
    taus = dict(cal.tau) if tau is None else {"eq7": tau, "map": tau}
    return LoopSettings(taus, tuple(thresholds or (math.inf,) * 4), **kw)


def test_decide_follows_the_stated_protocols():
    u, s = [0.9, 0.5, 0.7, 0.6], [0.1, 0.2, 0.8, 0.3]
    assert decide(u, s, 3, tau=0.55, threshold=0.25, protocol="paper") == (0, 1)  # first view with U < tau
    assert decide(u, s, 3, tau=0.1, threshold=0.25, protocol="paper") == (0, 1)  # none: the lowest U visited
    assert decide(u, s, 3, tau=0.1, threshold=0.25, protocol="evidence") == (1, 2)  # the highest score visited
    assert decide(u, s, 0, tau=0.1, threshold=0.25, protocol="evidence") == (0, 0)  # budget 0: the first view
    assert decide(u, s, 1, tau=0.1, threshold=0.15, protocol="evidence") == (1, 1)
    with pytest.raises(ValueError, match="protocol"):
        decide(u, s, 3, 0.1, 0.25, "vote")


def test_thresholds_come_from_normal_objects_that_are_not_test_objects(trained):
    cal, dm, cases = trained["calibration"], trained["datamodule"], trained["calibration_cases"]
    test_objects = {f"{r.category}/{r.object}" for r in dm.test_records}
    fit_objects = {f"{r.category}/{r.object}" for r in dm.train_records}
    val_objects = {f"{r.category}/{r.object}" for r in dm.val_records}
    assert cal.objects and set(cal.objects) <= val_objects and not set(cal.objects) & (test_objects | fit_objects)
    assert all(c.label == 0 for c in cases) and cal.cases == len(cases)
    own = [trained["scorer"](trained["env"].reset(c).image).uncertainties["eq7"] for c in cases]
    assert cal.tau["eq7"] == pytest.approx(float(np.quantile(own, 0.9)), rel=1e-5)
    assert set(cal.prior["eq7"]) == {"I01", "I02"}
    thresholds = _thresholds(trained, EvidenceSeekingPolicy())
    assert list(thresholds) == sorted(thresholds)  # a max over more views: a higher null quantile
    passive = _thresholds(trained, PassivePolicy())
    starts = [trained["scorer"](trained["env"].reset(c).image).score for c in cases]
    assert passive[0] == float(np.quantile(starts, 0.95, method="higher"))
    assert np.mean(np.array(starts) > passive[0]) <= 0.05
    fake = [dataclasses.replace(r, label=1) for r in run_policy(
        trained["env"], PassivePolicy(), "passive", trained["scorer"], cases[:2], LoopSettings({}, (math.inf,) * 4),
        seed=0)[0]]
    with pytest.raises(ValueError, match="normal"):
        decision_thresholds(fake, 3, 0.05)


def test_a_plainly_visible_defect_is_decided_at_step_zero(trained):
    env, scorer = trained["env"], trained["scorer"]
    policy = UncertaintyGreedyPolicy()  # the paper's loop (Eq. 7)
    thresholds = _thresholds(trained, policy, "paper")
    case = _case("NG/100", 0, "I01", 1)
    result = run_case(env, policy, "paper", scorer, case, _settings(trained, thresholds=thresholds))
    first = result.steps[0]
    assert first.defect_pixels == 36
    assert first.uncertainty < trained["calibration"].tau["eq7"]  # a familiar view ...
    assert first.score > thresholds[0]  # ... with plain defect evidence
    assert result.stop == "tau" and result.moves == 0 and env.log == [("observe", Pose(0.0))]
    assert result.decisions == [1, 1, 1, 1] and result.correct()[0] == 1


def test_a_policy_stops_once_a_view_scores_above_the_decision_threshold(trained):
    env, scorer = trained["env"], trained["scorer"]
    case = _case("NG/101", 120, "I02", 1)  # the defect shows only from A000
    probe = run_case(env, RandomPolicy(), "random", scorer, case, _settings(trained, thresholds=(math.inf,) * 4))
    scores = [s.score for s in probe.steps]
    assert probe.stop in ("budget", "covered") and len(scores) >= 2
    threshold = float(np.mean(sorted(scores)[-2:]))  # only the best view exceeds it
    best = int(np.argmax(scores))
    result = run_case(env, RandomPolicy(), "random", scorer, case, _settings(trained, thresholds=(threshold,) * 4))
    assert result.stop == "evidence" and result.moves == best  # the same views, up to the first above
    assert [s.pose for s in result.steps] == [s.pose for s in probe.steps[: best + 1]]
    assert result.decisions[-1] == 1


def test_a_score_reference_standardises_what_the_loop_and_the_policy_see(trained):
    env, scorer, cases = trained["env"], trained["scorer"], trained["calibration_cases"]
    starts, _ = run_policy(env, PassivePolicy(), "passive", scorer, cases, LoopSettings({}, (math.inf,) * 4), seed=0)
    reference = ScoreReference.fit([r.steps[0].score for r in starts], [r.category for r in starts],
                                   [r.rig for r in starts], ["category", "rig"], 2)
    case = _case("NG/101", 120, "I02", 1)
    raw = run_case(env, RandomPolicy(), "random", scorer, case, _settings(trained))
    spy = _Spy(RandomPolicy())
    result = run_case(env, spy, "random", scorer, case, _settings(trained, reference=reference))
    assert [s.pose for s in result.steps] == [s.pose for s in raw.steps]  # the same views ...
    for step, before in zip(result.steps, raw.steps):  # ... whose scores are standardised by Plate / I02's normals
        assert step.raw_score == pytest.approx(before.score, rel=1e-6)
        assert step.score == pytest.approx(reference.standardise(before.score, "Plate", "I02"), rel=1e-6)
    shown = spy.shown[-1]
    assert shown and [seen.score for seen in shown] == [s.score for s in result.steps[: len(shown)]]
    assert result.statistics[-1] == max(s.score for s in result.steps)


@pytest.mark.parametrize("protocol", ["paper", "evidence"])
def test_a_case_that_exhausts_its_moves_follows_the_stated_protocol(trained, protocol):
    env, scorer = trained["env"], trained["scorer"]
    settings = _settings(trained, tau=-math.inf, thresholds=(math.inf,) * 4, coverage_target=1.0)
    result = run_case(env, CoveragePolicy(protocol, "eq7"), "coverage", scorer, _case("NG/101", 60, "I02", 1), settings)
    assert result.stop == "budget" and result.moves == 3
    u = [s.uncertainty for s in result.steps]
    s = [s.score for s in result.steps]
    chosen = int(np.argmin(u)) if protocol == "paper" else int(np.argmax(s))
    assert result.decided_at[3] == chosen and result.statistics[3] == s[chosen]
    assert result.decided_at[0] == 0  # with no move allowed the first view decides
    assert [p for kind, p in env.log] == [Pose.from_dict(st.pose) for st in result.steps]  # one capture per view


def test_a_case_whose_defect_is_hidden_at_the_start_is_moved_until_the_surface_is_covered(trained):
    env, scorer = trained["env"], trained["scorer"]
    settings = _settings(trained, thresholds=(math.inf,) * 4, coverage_target=0.9)  # no evidence stop
    result = run_case(env, EvidenceSeekingPolicy(), "evidence_seeking", scorer, _case("NG/101", 180, "I01", 1),
                      settings)
    visited = [Pose.from_dict(s.pose).angle_deg for s in result.steps]
    coverage = [s.coverage for s in result.steps]
    assert result.steps[0].defect_pixels == 0 and visited[1] == 0.0  # first to the unseen side: the defect
    assert result.steps[1].defect_pixels == 36
    assert coverage == sorted(coverage) and coverage[0] < 0.9
    assert result.stop == "covered" and coverage[-1] >= 0.9 and coverage[-2] < 0.9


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
        self.shown.append(tuple(history))
        return self.inner.select(history, options, peek)


POLICIES = [PassivePolicy, RandomPolicy, CoveragePolicy, UncertaintyGreedyPolicy, EvidenceSeekingPolicy, OraclePolicy]


@pytest.mark.parametrize("policy", POLICIES)
def test_a_policy_never_sees_an_observation_it_has_not_moved_to(trained, policy):
    env, scorer = trained["env"], trained["scorer"]
    spy = _Spy(policy())
    spy.setup(trained["calibration"])
    cases = (_case(trained["goods"][0], 0, "I02", 0), _case("NG/101", 120, "I02", 1))
    prescan = {c.case_id: prescan_case(env, scorer, c) for c in cases}  # the score oracle's privilege
    settings = _settings(trained, tau=-math.inf, thresholds=(math.inf,) * 4, prescan=prescan)
    for case in cases:
        spy.shown.clear()
        result = run_case(env, spy, policy.__name__, scorer, case, settings)
        assert result.failure is None
        visited = [Pose.from_dict(s.pose) for s in result.steps]
        observed = [p for kind, p in env.log if kind == "observe"]
        assert observed == visited and not [k for k, _ in env.log if k != "observe"]  # no image of an unvisited pose
        for k, shown in enumerate(spy.shown):
            assert [h.pose for h in shown] == visited[: k + 1]  # the policy is told only about visited views
        assert (result.peeks > 0) == (policy is OraclePolicy) or result.moves == 0


def test_the_score_oracle_moves_once_to_the_extreme_prescanned_view_and_decides_there(trained):
    """Defective: the highest pre-scanned score (the defect's view A000); normal: the lowest; it decides at that
    view, and the loop's score there is the pre-scan's (replay's images are fixed)."""
    env, scorer = trained["env"], trained["scorer"]
    for case in (_case("NG/101", 120, "I02", 1), _case(trained["goods"][0], 0, "I02", 0)):
        scan = prescan_case(env, scorer, case)
        scores = {Pose.from_dict(v.pose): v.score for v in [scan.start, *scan.poses]}
        best = (max if case.label else min)(scores, key=scores.get)
        result = run_case(env, OraclePolicy(), "oracle", scorer, case,
                          _settings(trained, thresholds=(math.inf,) * 4, prescan={case.case_id: scan}))
        assert result.protocol == "oracle" and result.moves == (best != case.initial_pose)
        assert Pose.from_dict(result.steps[-1].pose) == best and result.steps[-1].score == scores[best]
        assert result.decided_at == [0] + [len(result.steps) - 1] * 3
        assert result.statistics[1:] == [scan.highest(3) if case.label else scan.lowest(3)] * 3
    missing = run_case(env, OraclePolicy(), "oracle", scorer, _case("NG/101", 120, "I02", 1), _settings(trained))
    assert "needs the case's pre-scan" in missing.failure


def test_policies_see_no_ground_truth_and_corrupted_truth_changes_no_action(trained, monkeypatch):
    from pico_lab.active.policy import PolicyContext, Seen

    assert {f.name for f in dataclasses.fields(Seen)} == {"pose", "uncertainty", "score"}
    assert {f.name for f in dataclasses.fields(PolicyContext)} == {
        "category", "rig", "initial_pose", "candidates", "coverage"}
    env, scorer = trained["env"], trained["scorer"]
    settings = _settings(trained, thresholds=(math.inf,) * 4)
    case = _case("NG/101", 120, "I02", 1)
    rng = np.random.default_rng(5)

    def actions(run_env, run_case_):
        out = {}
        for policy in POLICIES[:-1]:  # every policy but the oracle, whose privilege is the truth
            instance = policy()
            instance.setup(trained["calibration"])
            result = run_case(run_env, instance, policy.__name__, scorer, run_case_, settings)
            out[policy.__name__] = [s.pose for s in result.steps]
        return out

    clean = actions(env, case)
    load = env._load

    def corrupted(pose):
        obs = load(pose)
        return dataclasses.replace(obs, mask=rng.uniform(size=obs.mask.shape) > 0.5)

    monkeypatch.setattr(env, "_load", corrupted)
    noisy_case = dataclasses.replace(case, label=0, reason="nonsense",
                                     truth={"poses": {"0": {"defect_pixels": 10**6}}, "visible_poses": ["60"]})
    assert actions(env, noisy_case) == clean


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
    assert all(r.failure is None and len(r.decisions) == 4 for r in results)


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
        if case.label:  # the starting view hides the defect, another view shows it (no washed-out view here)
            assert case.reason == "occluded" and start["defect_pixels"] == 0 and case.truth["visible_poses"] == ["0"]
            assert case.kind == "hidden"
        else:
            assert case.reason == "glare" and start["object_glare"] >= 0.03 and case.initial_pose.angle_deg <= 120
            assert case.kind == "nuisance"
    assert stats["kinds"] == {"hidden": 2, "nuisance": 2}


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
    from pico_lab.active.experiment import load_detector, make_scorer
    from pico_lab.reports.active_report import write_report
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
    module = load_detector(str(tmp_path / "rdpp" / "checkpoints" / "last.ckpt"), None)
    assert type(module.model).__name__ == "RDPP" and math.isfinite(float(module.image_threshold))
    other = make_scorer(module, OmegaConf.create({"autocast": "auto", "batch_size": 4}))  # as active.* sets them
    cases = [_case(trained["goods"][0], 0, "I02", 0), _case("NG/101", 120, "I02", 1)]
    results, extra = run_policy(
        trained["env"],
        PassivePolicy(),
        "passive",
        trained["scorer"],
        cases,
        _settings(trained),
        seed=0,
        passive_scorers={"rdpp": other},
    )
    assert other.calls == len(cases) and len(extra["rdpp"]) == len(cases)
    assert all(math.isfinite(v) for v in extra["rdpp"])
    outcomes = {"rdpp": [int(int(v > 0.5) == c.label) for v, c in zip(extra["rdpp"], cases)]}
    runs, more = {"replay": {"passive": results}}, {"replay": outcomes}
    metrics = write_report(tmp_path, runs, more, {"replay": trained["calibration"].to_dict()}, 3, 0)
    row = next(r for r in metrics["rows"] if r["policy"] == "passive (rdpp)")
    assert row["n"] == len(cases) and row["acc@0"] == sum(outcomes["rdpp"]) / len(cases)


def _context(rig: str = "I07") -> PolicyContext:
    return PolicyContext("Plate", rig, Pose(0.0), tuple(Pose(a) for a in range(0, 360, 30)))


def test_uncertainty_greedy_expects_the_validation_prior_updated_by_what_it_has_seen():
    prior = {"I07": {"A000": 1.0, "A060": 0.2, "A120": 0.6, "A180": 0.3, "A240": 0.9, "A300": 0.8}}
    policy = UncertaintyGreedyPolicy(length_scale_deg=45.0, prior_strength=1.0)
    policy.setup(Calibration({"eq7": 0.1}, 0.9, 0.05, 6, ["I07"], prior={"eq7": prior}))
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
