"""``env=replay``: an M2AD-layout data set's recorded views as the discrete pose set (the same policies on real data).

M2AD photographs every object at 12 turntable views (A000..A330) under 10 illuminations; PiCo-Sim
writes the same layout. A case is a *test* object (never a training or validation object) under
one illumination, starting at one of its views; moving means switching to another recorded view
of the same object under the same illumination (the light is fixed in the cell, the object turns).
Moves are instantaneous and always succeed. Hard starting views are picked from the recorded
ground truth only (:mod:`pico_lab.active.hard_cases`): the defect mask of the view (empty = the
defect is not visible) and the image's glare / dark-pixel fractions (no shadow-free reference
exists for recorded data, so shadow is the fraction of pixels at most ``shadow_level``).

Calibration cases are the validation split's normal objects (held out of fitting, never test objects).
The object's silhouette comes from the difference to an image of the empty cell (``background``); without
one it is unknown and every pixel counts. The surface model is :class:`~pico_lab.active.coverage.AngularCoverage`
(no geometry is recorded).
"""

from __future__ import annotations

import dataclasses
import time
import zlib
from collections import defaultdict

import numpy as np

from pico_lab.active.case_search import HardCaseSearch
from pico_lab.active.cases import Case
from pico_lab.active.coverage import foreground_from_background
from pico_lab.active.env import ActiveEnv, EnvContext, EnvError, MoveReport, Observation
from pico_lab.active.hard_cases import KINDS, HardCaseCriteria, view_stats
from pico_lab.active.poses import Pose
from pico_lab.data.records import SampleRecord, read_mask, read_rgb
from pico_lab.registry import register


@register("env", "replay")
class ReplayEnv(ActiveEnv):
    """Recorded views of an M2AD-layout root. All arguments are YAML keys.

    ``root``: the data set (null: the one the checkpoint was trained on — its test split);
    ``categories`` / ``illuminations``: restrict the cases (null: all); ``criteria``: overrides of
    :class:`~pico_lab.active.hard_cases.HardCaseCriteria` for recorded data; ``background``: an image of
    the empty cell (same camera) for the object's silhouette (null: none, every pixel counts);
    ``foreground_threshold``: the channel difference that counts as object.
    """

    name = "replay"

    def __init__(
        self,
        root: str | None = None,
        categories: list[str] | None = None,
        illuminations: list[str] | None = None,
        criteria: dict | None = None,
        background: str | None = None,
        foreground_threshold: float = 25.0,
    ) -> None:
        super().__init__()
        self.background_path = background
        self.foreground_threshold = float(foreground_threshold)
        self._background: np.ndarray | None = None
        self.root = root
        self.categories = list(categories) if categories else None
        self.illuminations = list(illuminations) if illuminations else None
        self.criteria = HardCaseCriteria.from_dict(criteria, "env.criteria")
        self._objects: dict[tuple[str, str], dict[tuple[str, str], SampleRecord]] = {}
        self._calibration_objects: dict[tuple[str, str], dict[tuple[str, str], SampleRecord]] = {}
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
        self._calibration_objects = defaultdict(dict)
        for record in context.validation:
            if record.label or record.object_label:
                raise EnvError(f"replay: calibration records must be normal; {record.path} is not")
            self._calibration_objects[(record.category, record.object)][(record.view, record.illumination)] = record
        if self.background_path:
            self._background = np.ascontiguousarray(read_rgb(self.background_path))
        self._source = root

    @staticmethod
    def _data_root(data: dict) -> str:
        """The root of the checkpoint's data set (rendering PiCo-Sim first if it is not on disk)."""
        if data.get("root"):
            return str(data["root"])
        if data.get("sim"):
            from pico_lab.sim.dataset import SimDatasetConfig, ensure_dataset

            sim = SimDatasetConfig.from_dict(data["sim"])
            return str(ensure_dataset(sim, data["data_dir"], data.get("render_processes", 1)))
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
            "generator": 2,
        }

    def _images(self, key: tuple[str, str]) -> dict[tuple[str, str], SampleRecord]:
        if key in self._objects:
            return self._objects[key]
        if key in self._calibration_objects:
            return self._calibration_objects[key]
        raise EnvError(f"replay: object {key} is in neither the test split nor the validation split of {self._source}")

    def _views(self, key: tuple[str, str], light: str) -> list[Pose]:
        return sorted({Pose.from_view(v) for v, i in self._images(key) if i == light}, key=lambda p: p.angle_deg)

    def candidates(self) -> list[Pose]:
        if self.case is None:
            return []
        return self._views((self.case.category, self.case.object), self.case.rig)

    # ------------------------------------------------------------------ cases
    def generate_cases(self, num_cases: int, seed: int) -> tuple[list[Case], dict]:
        search = HardCaseSearch(self.name, num_cases, self.criteria)
        keys = sorted(self._objects)
        order = np.random.default_rng([seed, 11]).permutation(len(keys))
        for k in order:
            if search.complete:
                break
            category, obj = keys[k]
            images = self._objects[keys[k]]
            label = next(iter(images.values())).object_label
            if not search.wants(label):
                continue
            rng = np.random.default_rng([seed, zlib.crc32(f"{category}/{obj}".encode())])
            lights = sorted({i for _, i in images})
            light = lights[int(rng.integers(len(lights)))]
            search.stats["surveyed"] += 1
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
            # recorded data may not hold every kind: the kinds short of their quota first, then the others
            lacking = search.lacking(label)
            kinds = lacking + tuple(k for k in KINDS if k not in lacking and (k != "nuisance") == bool(label))
            hard = search.pick(per_pose, label, rng, kinds, obj.split("/")[0])
            if hard is not None:
                search.add(Case("", self.name, category, obj, int(label), poses[hard.pose_key], light, hard.reason,
                                hard.truth, {"illumination": light}, hard.kind))
        return search.finish(
            lambda defective, normal, stats: (
                f"replay: the test split of {self._source} yields only {defective} defective / {normal} normal hard "
                f"cases ({num_cases} wanted; {stats}); relax env.criteria or lower active.num_cases"
            )
        )

    def calibration_cases(self, num_cases: int, seed: int, rigs: list[str] | None) -> tuple[list[Case], dict]:
        """The validation split's normal objects, each under every light of ``rigs`` (None: all recorded
        lights), starting at a uniformly drawn recorded view, until ``num_cases``."""
        start = time.perf_counter()
        pairs = sorted(
            (key, light)
            for key, images in self._calibration_objects.items()
            for light in sorted({i for _, i in images})
            if rigs is None or light in rigs
        )
        order = np.random.default_rng([seed, 13]).permutation(len(pairs))
        cases = []
        for k in order[:num_cases]:
            (category, obj), light = pairs[k]
            rng = np.random.default_rng([seed, zlib.crc32(f"{category}/{obj}/{light}".encode())])
            poses = self._views((category, obj), light)
            per_pose = {
                p.key: view_stats(
                    np.ascontiguousarray(read_rgb(self._calibration_objects[(category, obj)][(p.view, light)].path)),
                    None,
                    None,
                    self.criteria,
                )
                for p in poses
            }
            pose = poses[int(rng.integers(len(poses)))]
            cases.append(
                Case(
                    f"{self.name}-cal-{len(cases):04d}", self.name, category, obj, 0, pose, light, "calibration",
                    {"start": per_pose[pose.key], "poses": per_pose, "visible_poses": []},
                    {"illumination": light, "split": "val"}, "calibration",
                )
            )
        stats = {"pairs": len(pairs), "rigs": rigs, "seconds": round(time.perf_counter() - start, 1)}
        return cases, stats

    # ------------------------------------------------------------------ episode
    def _record(self, pose: Pose) -> SampleRecord:
        key = (self.case.category, self.case.object)
        record = self._images(key).get((pose.view, self.case.rig))
        if record is None:
            raise EnvError(f"replay: {key[0]}/{key[1]} has no recorded image {pose.view}_{self.case.rig}.png")
        return record

    def _reset(self, case: Case) -> None:
        self._record(case.initial_pose)

    def _load(self, pose: Pose) -> Observation:
        record = self._record(pose)
        image = np.ascontiguousarray(read_rgb(record.path))
        mask = read_mask(record.mask_path) if record.mask_path else np.zeros(image.shape[:2], bool)
        foreground = None
        if self._background is not None:
            foreground = foreground_from_background(image, self._background, self.foreground_threshold)
        return Observation(pose, image, self.case.rig, mask, foreground)

    def _capture(self) -> Observation:
        return self._load(self.pose)

    def _capture_at(self, pose: Pose) -> Observation:
        return self._load(pose)

    def _move(self, pose: Pose) -> MoveReport:
        self._record(pose)
        return MoveReport(pose, True, settle_seconds=0.0, orientation_error_deg=0.0, position_error_mm=0.0)
