"""The ``sim_arm`` environment with the real MuJoCo cell, mink IK and physics moves."""

from __future__ import annotations

import numpy as np
import pytest

from pico_lab.active.cases import Case
from pico_lab.active.env import EnvContext, EnvError
from pico_lab.active.poses import Pose
from pico_lab.sim.dataset import SimDatasetConfig
from pico_lab.sim.ik import view_rotation
from plugins.envs.sim_arm import SimArmEnv, rotation_error_deg

# A cheaper render (smaller image, shadow map, no multisampling); the geometry and physics are the defaults.
SIM = SimDatasetConfig(categories=("Car",), image_size=96, shadow_size=256, cell={"offsamples": 0}).to_dict()
FAR = Pose(0.0, (180.0, 0.0))  # upside down at the inspection point: beyond what the UR5e can reach


def _case(pose: Pose | None = None, status: str = "Good") -> Case:
    pose = pose or Pose(0.0)
    return Case(
        "test-0",
        "sim_arm",
        "Car",
        f"{status}/0000",
        int(status == "NG"),
        pose,
        "I07",
        "test",
        recipe={"status": status, "index": 0, "seed": 0},
    )


@pytest.fixture(scope="module")
def env():
    environment = SimArmEnv(tilts=[[0.0, 0.0], list(FAR.tilt_deg)], max_tilt_deg=200.0, rigs=["I07"])
    environment.setup(EnvContext(data={"sim": SIM}))
    yield environment
    environment.close()


def test_candidates_are_capture_views_and_interpolations_inside_the_trained_range():
    env = SimArmEnv()
    env.setup(EnvContext(data={"sim": SIM}))
    assert sorted({p.angle_deg for p in env.candidates()}) == list(range(0, 360, 30))
    with pytest.raises(ValueError, match="outside the pose range"):
        SimArmEnv(angles=[30.0, 90.0]).setup(EnvContext(data={"sim": {**SIM, "views": [0, 60]}}))
    with pytest.raises(ValueError, match="tilts"):
        SimArmEnv(tilts=[[20.0, 0.0]]).setup(EnvContext(data={"sim": SIM}))
    with pytest.raises(EnvError, match="data=pico_sim"):
        SimArmEnv().setup(EnvContext(data={"_target_": "pico_lab.data.m2ad.M2ADDataModule"}))


def test_the_arm_reaches_a_reachable_pose_through_physics_within_tolerance(env):
    first = env.reset(_case())
    q_before = env.arm_q.copy()
    report, seen = env.move(Pose(150.0))
    assert report.ok, report.reason
    assert report.steps > 50 and report.settle_seconds > 0.1  # driven by the actuators, not placed
    assert report.orientation_error_deg < 1.0 and report.position_error_mm < 5.0
    assert not np.allclose(env.arm_q, q_before, atol=0.1)
    # check independently of the report: the held object's frame against the target orientation
    cell = env._station_now.cell
    position, rotation = cell.object_pose()
    target = view_rotation(150.0, tuple(np.degrees(env._object.grasp_tilt)))
    assert rotation_error_deg(target, rotation) < 1.0
    assert np.linalg.norm(position - np.asarray(cell.cfg.inspection_point)) < 5e-3
    assert seen.pose == Pose(150.0) and np.abs(seen.image.astype(int) - first.image.astype(int)).mean() > 2
    assert env.log == [("observe", Pose(0.0)), ("observe", Pose(150.0))]


def test_an_unreachable_pose_is_reported_and_nothing_is_teleported(env):
    env.reset(_case())
    q_before = env.arm_q.copy()
    report, seen = env.move(FAR)
    assert not report.ok and "unreachable" in report.reason and seen is None
    assert np.allclose(env.arm_q, q_before, atol=1e-6) and env.pose == Pose(0.0)
    assert env.log == [("observe", Pose(0.0))]
    with pytest.raises(EnvError, match="unreachable"):
        env.reset(_case(FAR))  # a case whose starting pose is out of reach cannot be presented
    env.reset(_case())
    with pytest.raises(ValueError, match="not a candidate pose"):
        env.move(Pose(15.0))


def test_the_view_at_a_pose_does_not_depend_on_the_path_that_reached_it(env):
    """start -> 60 deg -> 180 deg shows exactly the image of start -> 180 deg (the pre-scan's move), and a failed
    move in between changes nothing: what a policy sees at a pose is what the pre-scan scored there. Without the
    restart from the settled start state the grasped object settles differently (edges differ by ~100 levels)."""
    env.reset(_case())
    _, direct = env.move(Pose(180.0))
    env.reset(_case())
    env.move(Pose(60.0))
    failed, _ = env.move(FAR)
    assert not failed.ok
    _, via = env.move(Pose(180.0))
    assert np.array_equal(direct.image, via.image) and np.array_equal(direct.foreground, via.foreground)


def test_capture_views_are_trained_poses_and_the_views_between_them_are_not():
    env = SimArmEnv()  # capture views every 60 degrees, one interpolation per gap
    env.setup(EnvContext(data={"sim": SIM}))
    trained = sorted(p.angle_deg for p in env.candidates() if env.trained_pose(p))
    between = sorted(p.angle_deg for p in env.candidates() if not env.trained_pose(p))
    assert trained == sorted(float(v) for v in env.sim.views) and between == [a + 30.0 for a in trained]


def test_a_defective_case_is_rebuilt_identically_and_its_mask_follows_the_pose(env):
    a = env.reset(_case(Pose(270.0), "NG"))
    b = env.reset(_case(Pose(270.0), "NG"))
    assert np.array_equal(a.image, b.image) and np.array_equal(a.mask, b.mask)
    assert a.mask.any()  # the +x defect side faces the camera at 270 degrees
    _, back = env.move(Pose(90.0))
    assert not back.mask.any()  # ... and is hidden by the object itself at 90 degrees


def test_the_surface_model_projects_onto_the_object_and_follows_the_pose(env):
    """The class's defect-free template at the object's known pose, through the inspection camera: the points
    it calls visible land on the rendered silhouette, and turning the object half a turn shows other points."""
    first = env.reset(_case(Pose(0.0)))
    model = env.coverage_model()
    visible = model.visible(Pose(0.0))
    assert 0.15 * model.size < visible.sum() < 0.7 * model.size
    _, pixel = model._view(Pose(0.0))
    on_object = first.foreground[pixel[visible, 1], pixel[visible, 0]]
    assert on_object.mean() > 0.85, on_object.mean()
    opposite = model.visible(Pose(180.0))
    assert (visible & opposite).sum() < 0.25 * visible.sum()
    reliable = model.reliable(Pose(0.0), first.image, first.foreground)
    assert not (reliable & ~visible).any() and reliable.sum() > 0.3 * visible.sum()
    glare = first.image.copy()
    glare[first.foreground] = 255  # the whole object washed out: nothing is seen reliably
    assert not model.reliable(Pose(0.0), glare, first.foreground).any()
