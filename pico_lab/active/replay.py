"""``env=replay``: an M2AD-layout data set's recorded views as the discrete pose set (issue #8, item 2).

M2AD photographs every object at 12 turntable views (A000..A330) under 10 illuminations; PiCo-Sim
writes the same layout. A case is a *test* object (never a training or validation object) under
one illumination, starting at one of its views; moving means switching to another recorded view
of the same object under the same illumination (the light is fixed in the cell, the object turns).
Moves are instantaneous and always succeed. Hard starting views are picked from the recorded
ground truth only (:mod:`pico_lab.active.hard_cases`): the defect mask of the view (empty = the
defect is not visible) and the image's glare / dark-pixel fractions (no shadow-free reference
exists for recorded data, so shadow is the fraction of pixels at most ``shadow_level``).
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from collections import defaultdict

import numpy as np

from pico_lab.active.cases import Case, interleave
from pico_lab.active.env import ActiveEnv, EnvContext, EnvError, MoveReport, Observation, TooFewCases
from pico_lab.active.hard_cases import HardCaseCriteria, defect_visible, pick_hard_start, view_stats
from pico_lab.active.poses import Pose
from pico_lab.data.records import SampleRecord, read_mask, read_rgb
from pico_lab.registry import register


@register("env", "replay")
class ReplayEnv(ActiveEnv):
    """Recorded views of an M2AD-layout root. All arguments are YAML keys.

    ``root``: the data set (null: the one the checkpoint was trained on — its test split);
    ``categories`` / ``illuminations``: restrict the cases (null: all); ``criteria``: overrides of
    :class:`~pico_lab.active.hard_cases.HardCaseCriteria` for recorded data.
    """

    name = "replay"

    def __init__(
        self,
        root: str | None = None,
        categories: list[str] | None = None,
        illuminations: list[str] | None = None,
        criteria: dict | None = None,
    ) -> None:
        super().__init__()
        self.root = root
        self.categories = list(categories) if categories else None
        self.illuminations = list(illuminations) if illuminations else None
        self.criteria = HardCaseCriteria.from_dict(criteria, "env.criteria")
        self._objects: dict[tuple[str, str], dict[tuple[str, str], SampleRecord]] = {}
        self._source = ""

    # ------------------------------------------------------------------ set-up
    def setup(self, context: EnvContext) -> None:
        from pico_lab.data.m2ad import scan_m2ad

        data = context.data
        if self.root is not None:
            root = str(self.root)
        else:
            root = self._data_root(data)
        _, test = scan_m2ad(
            root,
            self.categories or data.get("categories"),
            data.get("views"),
            self.illuminations or data.get("illuminations"),
            float(data.get("train_ratio", 0.6)),
            int(data.get("split_seed", 42)),
            "header",
            False,
            "raise",
        )
        self._objects = defaultdict(dict)
        for record in test:
            self._objects[(record.category, record.object)][(record.view, record.illumination)] = record
        if not self._objects:
            raise EnvError(f"replay: the test split of {root} holds no objects")
        self._source = root

    @staticmethod
    def _data_root(data: dict) -> str:
        """The root of the checkpoint's data set (rendering PiCo-Sim first if it is not on disk)."""
        if data.get("root"):
            return str(data["root"])
        if data.get("sim"):
            from pico_lab.sim.dataset import SimDatasetConfig, ensure_dataset

            sim = SimDatasetConfig.from_dict(data["sim"])
            return str(ensure_dataset(sim, data["data_dir"], int(data.get("render_processes", 1))))
        raise EnvError(
            f"replay: the checkpoint's data config ({data.get('_target_')}) names no M2AD-layout root; "
            "set env.root=/path/to/M2AD"
        )

    def settings(self) -> dict:
        return {
            "env": self.name,
            "root": self._source,
            "categories": self.categories,
            "illuminations": self.illuminations,
            "criteria": dataclasses.asdict(self.criteria),
            "generator": 1,
        }

    def _views(self, key: tuple[str, str], light: str) -> list[Pose]:
        return sorted({Pose.from_view(v) for v, i in self._objects[key] if i == light}, key=lambda p: p.angle_deg)

    def candidates(self) -> list[Pose]:
        if self.case is None:
            return []
        return self._views((self.case.category, self.case.object), self.case.rig)

    # ------------------------------------------------------------------ cases
    def generate_cases(self, num_cases: int, seed: int) -> tuple[list[Case], dict]:
        wanted = {1: num_cases // 2, 0: num_cases - num_cases // 2}
        found: dict[int, list[Case]] = {1: [], 0: []}
        stats = {"surveyed": 0, "no_hard_start": 0, "not_solvable": 0, "reasons": {}}
        start = time.perf_counter()
        keys = sorted(self._objects)
        order = np.random.default_rng([seed, 11]).permutation(len(keys))
        for k in order:
            if len(found[1]) >= wanted[1] and len(found[0]) >= wanted[0]:
                break
            category, obj = keys[k]
            images = self._objects[keys[k]]
            label = next(iter(images.values())).object_label
            if len(found[label]) >= wanted[label]:
                continue
            rng = np.random.default_rng([seed, zlib.crc32(f"{category}/{obj}".encode())])
            lights = sorted({i for _, i in images})
            light = lights[int(rng.integers(len(lights)))]
            stats["surveyed"] += 1
            per_pose, poses = {}, {}
            for pose in self._views(keys[k], light):
                poses[pose.key] = pose
                record = images[(pose.view, light)]
                mask = read_mask(record.mask_path) if record.mask_path else None
                if label and mask is None:
                    mask = np.zeros(read_rgb(record.path).shape[:2], bool)
                per_pose[pose.key] = view_stats(
                    np.ascontiguousarray(read_rgb(record.path)), mask if label else None, None, self.criteria
                )
            picked = pick_hard_start(per_pose, label, self.criteria, rng)
            if picked is None:
                solvable = any(defect_visible(s, self.criteria) for s in per_pose.values())
                stats["not_solvable" if label and not solvable else "no_hard_start"] += 1
                continue
            pose_key, reason = picked
            status = obj.split("/")[0]
            stats["reasons"][f"{status}:{reason}"] = stats["reasons"].get(f"{status}:{reason}", 0) + 1
            visible = [p for p, s in per_pose.items() if defect_visible(s, self.criteria)] if label else []
            found[label].append(
                Case(
                    "",
                    self.name,
                    category,
                    obj,
                    int(label),
                    poses[pose_key],
                    light,
                    reason,
                    {"start": per_pose[pose_key], "poses": per_pose, "visible_poses": visible},
                    {"illumination": light},
                )
            )
        stats["seconds"] = round(time.perf_counter() - start, 1)
        if any(len(found[k]) < wanted[k] for k in wanted):
            raise TooFewCases(
                f"replay: the test split of {self._source} yields only {len(found[1])} defective / {len(found[0])} "
                f"normal hard cases ({num_cases} wanted; {stats}); relax env.criteria or lower active.num_cases",
                found,
                wanted,
                stats,
            )
        return interleave(found, self.name), stats

    # ------------------------------------------------------------------ episode
    def _record(self, pose: Pose) -> SampleRecord:
        key = (self.case.category, self.case.object)
        if key not in self._objects:
            raise EnvError(f"replay: case {self.case.case_id}: object {key} is not in the test split of {self._source}")
        record = self._objects[key].get((pose.view, self.case.rig))
        if record is None:
            raise EnvError(f"replay: {key[0]}/{key[1]} has no recorded image {pose.view}_{self.case.rig}.png")
        return record

    def _reset(self, case: Case) -> None:
        self._record(case.initial_pose)

    def _load(self, pose: Pose) -> Observation:
        record = self._record(pose)
        image = np.ascontiguousarray(read_rgb(record.path))
        mask = read_mask(record.mask_path) if record.mask_path else np.zeros(image.shape[:2], bool)
        return Observation(pose, image, self.case.rig, mask)

    def _capture(self) -> Observation:
        return self._load(self.pose)

    def _capture_at(self, pose: Pose) -> Observation:
        return self._load(pose)

    def _move(self, pose: Pose) -> MoveReport:
        self._record(pose)
        return MoveReport(pose, True, settle_seconds=0.0, orientation_error_deg=0.0, position_error_mm=0.0)
