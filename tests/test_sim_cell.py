"""The PiCo-Sim robot cell with real MuJoCo, mink IK and offscreen rendering (EGL)."""

from __future__ import annotations

import numpy as np
import pytest

from pico_lab.sim.cell import GROUP_GHOST, InspectionCell
from pico_lab.sim.defects import DefectSampler, apply_defects
from pico_lab.sim.ik import ArmIK, view_rotation
from pico_lab.sim.motion import drive_to
from pico_lab.sim.objects import CATEGORIES, template
from pico_lab.sim.render import CellRenderer


@pytest.fixture(scope="module")
def car():
    cell = InspectionCell(template("Car"))
    cell.settle_gripper()
    renderer = CellRenderer(cell)
    yield cell, renderer, ArmIK(cell)
    renderer.close()


def test_every_category_has_fixed_parts_and_defect_side_parts():
    for tmpl in CATEGORIES.values():
        a, b = tmpl.nominal(), tmpl.instance(np.random.default_rng(3))
        assert len(a.parts) == len(b.parts) and [p.name for p in a.parts] == [p.name for p in b.parts]
        assert a.parts != b.parts and a.colors != b.colors  # per-object variation
        assert not np.array_equal(a.texture, b.texture)
        assert all(p.pos[0] > 0 for p in b.parts if p.removable in b.removal_groups())


def test_ik_puts_the_object_at_every_turntable_view(car):
    cell, _, ik = car
    point = np.asarray(cell.cfg.inspection_point)
    for angle in range(0, 360, 30):
        q = ik.solve_view(angle, (2.0, -1.0))
        cell.set_arm_qpos(q)
        pos, rot = cell.object_pose()
        assert np.linalg.norm(pos - point) < 1e-3
        assert np.allclose(rot, view_rotation(angle, (2.0, -1.0)), atol=5e-3)


def test_drive_to_moves_through_physics_and_settles_on_the_ik_pose(car):
    cell, _, ik = car
    start, goal = ik.solve_view(0), ik.solve_view(90)
    cell.set_arm_qpos(start)
    cell.data.ctrl[cell.index.arm_actuators] = start
    time_before = cell.data.time
    result = drive_to(cell, goal)
    assert result.settled and result.steps > 50 and cell.data.time - time_before == pytest.approx(result.seconds)
    assert result.max_joint_error < 2e-3
    pos, rot = cell.object_pose()
    assert np.linalg.norm(pos - np.asarray(cell.cfg.inspection_point)) < 3e-3
    assert np.allclose(rot, view_rotation(90), atol=1e-2)
    with pytest.raises(ValueError, match="outside the actuator ranges"):
        drive_to(cell, goal + 10.0)


def test_masks_are_occlusion_aware_segmentations_of_the_defect(car):
    cell, renderer, ik = car
    rng = np.random.default_rng(5)
    cell.apply_object(template("Car").instance(rng))
    renderer.upload_textures()
    cell.set_rig("I01")
    sampler = DefectSampler(cell)
    defect = sampler.sample(rng, "stain")
    front, back = ik.solve_view(270), ik.solve_view(90)  # the +x defect side faces / turns away from the camera
    cell.set_arm_qpos(front)
    clean = renderer.rgb().astype(int)
    apply_defects(cell, [defect])
    mask = renderer.defect_mask()
    stained = renderer.rgb().astype(int)
    changed = np.abs(stained - clean).sum(axis=2) > 6
    assert mask.sum() > 50
    assert (changed & mask).sum() / changed.sum() > 0.9  # what changed is where the mask says
    assert (changed & mask).sum() / mask.sum() > 0.6
    cell.set_arm_qpos(back)
    assert renderer.defect_mask().sum() == 0  # the geometry is there but hidden behind the car


def test_missing_part_is_removed_in_rgb_and_marked_in_the_mask(car):
    cell, renderer, ik = car
    rng = np.random.default_rng(8)
    cell.apply_object(template("Car").instance(rng))
    renderer.upload_textures()
    cell.set_rig("I01")
    cell.set_arm_qpos(ik.solve_view(300))
    intact = renderer.rgb().astype(int)
    defect = DefectSampler(cell).sample(rng, "missing")
    apply_defects(cell, [defect])
    assert all(cell.model.geom_group[cell.index.part_geoms[i]] == GROUP_GHOST for i in defect.ghost_parts)
    mask = renderer.defect_mask()
    changed = np.abs(renderer.rgb().astype(int) - intact).sum(axis=2) > 6
    assert mask.sum() > 20 and (changed & mask).sum() > 0.5 * mask.sum()


def test_light_rigs_change_the_image(car):
    cell, renderer, ik = car
    cell.set_arm_qpos(ik.solve_view(240))
    images = {}
    for rig in ("I01", "I04", "I07", "I09"):
        cell.set_rig(rig)
        images[rig] = renderer.rgb().astype(float)
    assert images["I09"].mean() < 0.6 * images["I01"].mean()  # dim rig
    for a in images:
        for b in images:
            if a < b:
                assert np.abs(images[a] - images[b]).mean() > 3.0, (a, b)
    with pytest.raises(KeyError, match="known rigs|cell rigs"):
        cell.set_rig("I99")


def test_color_variants_limits_objects_to_the_first_palette_colours():
    look = template("Car").looks["body"]
    one = {template("Car").instance(np.random.default_rng(i), color_variants=1).colors["body"] for i in range(20)}
    every = {template("Car").instance(np.random.default_rng(i), color_variants=None).colors["body"] for i in range(20)}
    nearest = lambda c: int(np.argmin([np.abs(np.subtract(c, p)).sum() for p in look.colors]))  # noqa: E731
    assert {nearest(c) for c in one} == {0}  # jittered around the first palette colour only
    assert len({nearest(c) for c in every}) == len(look.colors) > 1
