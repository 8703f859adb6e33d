"""The surface model of the evidence-seeking loop: sampling, projection, z-buffer, reliable pixels, tracking."""

from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from pico_lab.active.coverage import (
    AngularCoverage,
    CoverageTracker,
    MeshCoverage,
    PinholeCamera,
    foreground_from_background,
    primitive_area,
    reliable_pixels,
    sample_parts,
    sample_primitive,
)
from pico_lab.active.poses import Pose


@pytest.mark.parametrize("kind,size", [("box", (0.01, 0.02, 0.03)), ("sphere", (0.02, 0, 0)),
                                       ("cylinder", (0.01, 0.03, 0)), ("capsule", (0.01, 0.02, 0)),
                                       ("ellipsoid", (0.01, 0.02, 0.03))])
def test_points_lie_on_the_primitive_with_outward_unit_normals(kind, size):
    points, normals = sample_primitive(kind, size, 400, np.random.default_rng(0))
    a, b, c = size
    assert np.allclose(np.linalg.norm(normals, axis=1), 1.0)
    assert (np.einsum("ij,ij->i", points, normals) > 0).all()  # outward (every primitive holds its centre)
    if kind == "box":
        assert np.allclose(np.abs(points / np.array(size)).max(axis=1), 1.0)
    elif kind == "sphere":
        assert np.allclose(np.linalg.norm(points, axis=1), a)
    elif kind == "ellipsoid":
        assert np.allclose(((points / np.array(size)) ** 2).sum(axis=1), 1.0)
    elif kind == "cylinder":
        radial, z = np.linalg.norm(points[:, :2], axis=1), np.abs(points[:, 2])
        assert (np.isclose(radial, a) & (z <= b + 1e-12) | np.isclose(z, b) & (radial <= a + 1e-12)).all()
    else:
        axis = np.clip(points[:, 2], -b, b)
        assert np.allclose(np.linalg.norm(points - np.stack([0 * axis, 0 * axis, axis], 1), axis=1), a)
    assert primitive_area("sphere", (1.0, 0, 0)) == pytest.approx(4 * math.pi)
    assert primitive_area("cylinder", (1.0, 1.0, 0)) == pytest.approx(6 * math.pi)


def test_parts_get_points_by_area_in_the_object_frame():
    part = SimpleNamespace(kind="box", size=(0.01, 0.01, 0.01), pos=(0.1, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0))
    big = SimpleNamespace(kind="box", size=(0.03, 0.03, 0.03), pos=(0.0, 0.0, 0.0), quat=(1.0, 0.0, 0.0, 0.0))
    points, _ = sample_parts([part, big], total=1000)
    near = np.linalg.norm(points - [0.1, 0, 0], axis=1) < 0.02
    assert 80 <= near.sum() <= 120  # 1/10 of the area, 1/10 of the points


def _camera() -> PinholeCamera:
    # at (0, -1, 0) looking along +y (its -z), y up = world z: columns are camera x, y, z in world axes
    rotation = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])
    return PinholeCamera(np.array([0.0, -1.0, 0.0]), rotation, 10.0, 100)


def test_the_pinhole_projects_the_axis_to_the_centre_and_up_to_the_top():
    uv, depth = _camera().project(np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.05], [0.05, 0.0, 0.0]]))
    assert np.allclose(uv[0], [50, 50]) and depth[0] == pytest.approx(1.0)
    assert uv[1, 1] < 50 and uv[1, 0] == pytest.approx(50)  # up in the world: up in the image
    assert uv[2, 0] > 50  # right in the world: right in the image


def _cube_model(**kw) -> MeshCoverage:
    cube = SimpleNamespace(kind="box", size=(0.02, 0.02, 0.02), pos=(0, 0, 0), quat=(1.0, 0, 0, 0))
    points, normals = sample_parts([cube], total=3000)

    def frame(pose):
        t = math.radians(pose.angle_deg)
        return np.array([[math.cos(t), -math.sin(t), 0], [math.sin(t), math.cos(t), 0], [0, 0, 1.0]]), np.zeros(3)

    return MeshCoverage(points, normals, frame, _camera(), **kw)


def test_a_pose_shows_the_faces_towards_the_camera_only():
    model = _cube_model()
    visible = model.visible(Pose(0.0))
    facing = model.normals[:, 1] < -0.5  # the -y face looks at the camera at angle 0
    assert visible[facing].mean() > 0.95 and not visible[model.normals[:, 1] > 0.5].any()
    assert not visible[model.normals[:, 0] > 0.5].any()  # side faces are edge-on (grazing): not counted
    turned = model.visible(Pose(180.0))
    assert turned[model.normals[:, 1] > 0.5].mean() > 0.95 and not (turned & visible).any()


def test_a_nearer_surface_hides_the_one_behind_it():
    near = SimpleNamespace(kind="box", size=(0.02, 0.002, 0.02), pos=(0, -0.1, 0), quat=(1.0, 0, 0, 0))
    far = SimpleNamespace(kind="box", size=(0.02, 0.002, 0.02), pos=(0, 0.1, 0), quat=(1.0, 0, 0, 0))
    points, normals = sample_parts([near, far], total=4000)
    model = MeshCoverage(points, normals, lambda pose: (np.eye(3), np.zeros(3)), _camera())
    visible = model.visible(Pose(0.0))
    front = (normals[:, 1] < -0.5)
    assert visible[front & (points[:, 1] < 0)].mean() > 0.9  # the near plate's front face
    assert visible[front & (points[:, 1] > 0)].mean() < 0.3  # the far plate's front face: behind the near one


def test_reliable_pixels_exclude_glare_and_deep_shadow():
    image = np.full((4, 4, 3), 128, np.uint8)
    image[0, 0] = 250
    image[1, 1] = 10
    ok = reliable_pixels(image)
    assert not ok[0, 0] and not ok[1, 1] and ok.sum() == 14
    background = np.zeros((4, 4, 3), np.uint8)
    foreground = foreground_from_background(image, background)
    assert foreground.sum() == 15 and not foreground[1, 1]  # a near-black pixel matches the black background
    with pytest.raises(ValueError, match="differ"):
        foreground_from_background(image, background[:2])


def test_the_tracker_counts_gain_and_coverage_from_observed_images_only():
    model = AngularCoverage(bins=12, half_width_deg=75.0)
    poses = [Pose(a) for a in range(0, 360, 60)]
    tracker = CoverageTracker(model, poses)
    assert tracker.fraction() == 0.0 and tracker.gain(Pose(0.0)) == 5
    lit = np.full((32, 32, 3), 128, np.uint8)
    tracker.update(Pose(0.0), lit, None)
    assert tracker.fraction() == pytest.approx(5 / 12) and tracker.gain(Pose(0.0)) == 0
    assert tracker.gain(Pose(180.0)) == 5 and tracker.gain(Pose(60.0)) == 2
    washed = np.full((32, 32, 3), 255, np.uint8)
    tracker.update(Pose(180.0), washed, None)  # seen, but under glare: not reliably
    assert tracker.fraction() == pytest.approx(5 / 12) and tracker.gain(Pose(180.0)) == 5
