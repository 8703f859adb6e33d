"""``env=sim_arm``: the PiCo-Sim robot cell in closed loop (paper §3.6, Algorithm 1).

The cell (UR5e + Robotiq 2F-85, :mod:`pico_lab.sim.cell`) holds a *new* object — drawn with the
data set's jitter settings but from another seed, so never a training object — under one of the
cell's own rigs (default the data set's hard spot ``I04`` and glare ``I07``, which its detectors were trained
under; ``X01`` / ``X02``, never trained on, are the unseen-light study's: :mod:`pico_lab.sim.lights`;
``I01+I07`` switches two rigs on together). A move plans the joint
angles with ``mink`` (:class:`pico_lab.sim.ik.ArmIK`) and executes them with the arm's position
actuators through physics until settled (:func:`pico_lab.sim.motion.drive_to`); its report carries
the settle time and the final orientation / position error. Targets that IK cannot reach, that lie
outside the actuator ranges, or that do not settle within tolerance are reported as failed moves and
the arm stays where it was: nothing is teleported during an episode. Only the case set-up (the
object presented at its starting pose, as after a pick) places the arm directly, exactly as the data
set renderer does.

Every move starts from the case's settled starting state (as if the arm came back through the starting pose):
the grasped object settles a little differently after each path (views of one pose reached start -> A -> B and
start -> B differ by up to 140 grey levels at edges), so a path-dependent view would let a policy see images the
pre-scan never scored. From the same state MuJoCo is deterministic, so the view at a pose is the same whatever
the policy did before, and the pre-scan (:mod:`pico_lab.active.prescan`) scores exactly the images a policy
sees (``tests/test_active_arm.py``).

Candidate poses are the data set's capture views and the interpolations between neighbouring
views, with tilts within three standard deviations of the training jitter.

Hard cases are decided from ground truth per pixel (:mod:`pico_lab.sim.well_lit`: saturated, below an absolute
brightness floor, or in attached / cast shadow judged from the surface's orientation to the light), and a
defective case is kept only when some candidate pose shows at least ``criteria.well_lit_pixels`` well-lit defect
pixels (:mod:`pico_lab.active.hard_cases`). Defective cases follow the data set's defect-type proportions
(every type, missing parts included; :func:`defect_type_shares`), and each records its type.

Public to policies: the image and the object's silhouette (``foreground``: its physical parts in the
segmentation render, what background subtraction gives a real cell) and the surface model
(:class:`~pico_lab.active.coverage.MeshCoverage` on the class's nominal, defect-free template at the
object's known pose). The defect mask and ``Case.truth`` are for reports and the oracle only.
"""

from __future__ import annotations

import dataclasses
import logging
import time
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import mujoco
import numpy as np

from pico_lab.active.case_search import HardCaseSearch
from pico_lab.active.cases import Case
from pico_lab.active.coverage import MeshCoverage, PinholeCamera, sample_parts
from pico_lab.active.env import ActiveEnv, EnvContext, EnvError, MoveReport, Observation
from pico_lab.active.hard_cases import HardCaseCriteria, lacking_types, type_quotas
from pico_lab.active.poses import Pose, candidate_poses
from pico_lab.registry import register

log = logging.getLogger(__name__)


def defect_type_shares(sim, root, categories: list[str]) -> tuple[dict[str, float], str]:
    """(share per defect type, where it came from) for defective cases of ``categories``.

    The data set's own proportions: the defect types of its NG objects of those classes (``manifest.json``
    under ``root``); without a manifest, the proportions its sampler draws (each type a category supports
    equally likely, :meth:`pico_lab.sim.defects.DefectSampler.sample`, averaged over the categories)."""
    import json

    from pico_lab.sim.objects import template

    types = list(sim.defect_config().types)
    supported = {c: [t for t in types if t != "missing" or template(c).nominal().removal_groups()] for c in categories}
    manifest = Path(root) / "manifest.json" if root else None
    if manifest is not None and manifest.is_file():
        objects = json.loads(manifest.read_text()).get("objects") or []
        counts = dict.fromkeys(types, 0)
        for record in objects:
            defect = record.get("defect") or {}
            if record.get("status") == "NG" and record.get("category") in supported and defect.get("type") in counts:
                counts[defect["type"]] += 1
        total = sum(counts.values())
        if total:
            return {t: round(n / total, 6) for t, n in counts.items()}, f"{manifest.parent.name}/manifest.json"
    shares = dict.fromkeys(types, 0.0)
    for kinds in supported.values():
        for t in kinds:
            shares[t] += 1.0 / len(kinds) / len(categories)
    return {t: round(v, 6) for t, v in shares.items()}, "sampler"


@dataclass
class _Station:
    """Everything that renders one category: the compiled cell, its renderer, IK and defect sampler."""

    cell: Any
    renderer: Any
    ik: Any
    sampler: Any


def _physics_state(cell) -> np.ndarray:
    """The cell's whole integration state (positions, velocities, actuation, warm start, time): what
    :func:`_restore_physics` needs to continue exactly as from here."""
    spec = mujoco.mjtState.mjSTATE_INTEGRATION
    state = np.empty(mujoco.mj_stateSize(cell.model, spec))
    mujoco.mj_getState(cell.model, cell.data, state, spec)
    return state


def _restore_physics(cell, state: np.ndarray) -> None:
    """Put the cell back into ``state`` (from :func:`_physics_state`) and recompute what follows from it."""
    mujoco.mj_setState(cell.model, cell.data, state, mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(cell.model, cell.data)


def rotation_error_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle of the rotation taking ``a`` to ``b`` (degrees)."""
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(cos, -1.0, 1.0))))


class PoseError(NamedTuple):
    """How far the held object is from a pose: the rotation between them (degrees) and the offset of the object's
    centre from the inspection point (mm)."""

    orientation_deg: float
    position_mm: float


@register("env", "sim_arm")
class SimArmEnv(ActiveEnv):
    """Live-rendered PiCo-Sim cell; poses are reached by IK + physics. All arguments are YAML keys.

    ``angles``: candidate turntable angles (null: capture views + ``per_gap`` interpolations per gap);
    ``tilts``: candidate tilt offsets on top of the object's grasp tilt; ``rigs``: lights a case may get;
    ``object_seed``: seed namespace of the case objects (must differ from the data set's seed);
    ``criteria``: :class:`~pico_lab.active.hard_cases.HardCaseCriteria` overrides;
    ``move_seconds`` / ``joint_tolerance`` / ``speed_tolerance``: the physics move (``drive_to``);
    ``orientation_tolerance_deg`` / ``position_tolerance_mm``: when a settled move counts as reached;
    ``hold_seconds``: physics after the case set-up so the grasp settles; ``sim``: a PiCo-Sim config to
    use instead of the checkpoint's ``data.sim``; ``surface_points``: points of the surface model;
    ``defect_type_shares``: share per defect type of the defective cases (null: the data set's own,
    :func:`defect_type_shares`); ``reference_rig``: accepted so that older configs compose, no longer used
    (shadows are judged from the surface's orientation, :mod:`pico_lab.sim.well_lit`).
    """

    name = "sim_arm"

    def __init__(
        self,
        angles: list[float] | None = None,
        per_gap: int = 1,
        tilts: list[list[float]] | tuple = ((0.0, 0.0),),
        max_tilt_deg: float | None = None,
        rigs: list[str] | tuple[str, ...] = ("I04", "I07"),
        categories: list[str] | None = None,
        object_seed: int = 1000,
        criteria: dict | None = None,
        max_objects_per_case: int = 20,
        move_seconds: float = 6.0,
        joint_tolerance: float = 2e-3,
        speed_tolerance: float = 1e-2,
        orientation_tolerance_deg: float = 1.0,
        position_tolerance_mm: float = 5.0,
        hold_seconds: float = 0.2,
        sim: dict | None = None,
        surface_points: int = 1500,
        defect_type_shares: dict[str, float] | None = None,
        reference_rig: str | None = None,
    ) -> None:
        super().__init__()
        self.angles = None if angles is None else [float(a) for a in angles]
        self.per_gap = int(per_gap)
        self.tilts = [tuple(float(v) for v in t) for t in tilts]
        self.max_tilt_deg = max_tilt_deg
        self.rigs = list(rigs)
        if not self.rigs:
            raise ValueError("env.rigs must name at least one light rig (e.g. [I04, I07])")
        self.categories = list(categories) if categories else None
        self.object_seed = int(object_seed)
        self.criteria = HardCaseCriteria.from_dict(criteria, "env.criteria")
        self.max_objects_per_case = int(max_objects_per_case)
        self.move_seconds = float(move_seconds)
        self.joint_tolerance = float(joint_tolerance)
        self.speed_tolerance = float(speed_tolerance)
        self.orientation_tolerance_deg = float(orientation_tolerance_deg)
        self.position_tolerance_mm = float(position_tolerance_mm)
        self.hold_seconds = float(hold_seconds)
        self.sim_override = dict(sim) if sim else None
        self.surface_points = int(surface_points)
        self.reference_rig = reference_rig
        self._configured_shares = dict(defect_type_shares) if defect_type_shares else None
        self.defect_type_shares: dict[str, float] | None = None  # set by setup()
        self.type_source = ""
        self.sim = None
        self._stations: dict[str, _Station] = {}
        self._poses: list[Pose] = []
        self._object = None  # the ObjectInstance of the current case
        self._start_state: np.ndarray | None = None  # the case's settled start: every move begins there
        self._station_now: _Station | None = None
        self._surfaces: dict[str, tuple[np.ndarray, np.ndarray]] = {}

    # ------------------------------------------------------------------ set-up
    def setup(self, context: EnvContext) -> None:
        from pico_lab.sim.dataset import SimDatasetConfig
        from pico_lab.sim.lights import LIGHT_RIGS

        sim = self.sim_override or context.data.get("sim")
        if not sim:
            raise EnvError(
                "env=sim_arm renders the PiCo-Sim cell the model was trained on, but the checkpoint's data config "
                f"({context.data.get('_target_')}) has no 'sim' section; train on data=pico_sim or set env.sim"
            )
        self.sim = SimDatasetConfig.from_dict(sim)
        for rig in self.rigs:
            unknown = [r for r in rig.split("+") if r not in LIGHT_RIGS]
            if unknown:
                raise ValueError(f"env.rigs: {unknown} unknown; known rigs: {', '.join(LIGHT_RIGS)}")
        untrained = sorted({r for rig in self.rigs for r in rig.split("+")} - set(self.sim.illuminations))
        if untrained:
            log.warning(
                "sim_arm: rigs %s were not in the training illuminations %s", untrained, list(self.sim.illuminations)
            )
        categories = self.categories or list(self.sim.categories)
        unknown = [c for c in categories if c not in self.sim.categories]
        if unknown:
            raise ValueError(
                f"env.categories {unknown} are not classes the model was trained on ({list(self.sim.categories)})"
            )
        self.categories = categories
        if self.object_seed == self.sim.seed:
            raise ValueError(
                f"env.object_seed={self.object_seed} equals the data set's seed: the case objects "
                "would be the training objects; pick another seed namespace"
            )
        max_tilt = self.max_tilt_deg if self.max_tilt_deg is not None else 3.0 * self.sim.view_tilt_deg
        self._poses = candidate_poses(self.sim.views, self.angles, self.tilts, self.per_gap, max_tilt, "env")
        types = self.sim.defect_config().types
        if self._configured_shares is None:
            root = Path(str(context.data.get("data_dir") or context.data_dir)) / self.sim.directory_name()
            self.defect_type_shares, self.type_source = defect_type_shares(self.sim, root, self.categories)
        else:
            shares = self._configured_shares
            try:
                values = {t: float(v) for t, v in shares.items()}
            except (TypeError, ValueError):
                values = {}
            if not values or set(values) - set(types) or min(values.values()) < 0 or max(values.values()) <= 0:
                raise ValueError(
                    f"env.defect_type_shares {shares}: expected non-negative numbers for the data set's defect types "
                    f"{list(types)}, at least one positive"
                )
            self.defect_type_shares, self.type_source = values, "env.defect_type_shares"

    def settings(self) -> dict:
        return {
            "env": self.name,
            "poses": [p.key for p in self._poses],
            "rigs": self.rigs,
            "categories": self.categories,
            "object_seed": self.object_seed,
            "criteria": dataclasses.asdict(self.criteria),
            "defect_type_shares": self.defect_type_shares,
            "sim_hash": self.sim.config_hash() if self.sim else None,
            "generator": 3,  # 3: per-pixel well-lit measure, defect-type quotas
        }

    def candidates(self) -> list[Pose]:
        return list(self._poses)

    def trained_pose(self, pose: Pose) -> bool:
        """A capture view of the data set (any tilt within the training jitter); the interpolated angles between
        neighbouring views are shown by no training image."""
        return any(abs((pose.angle_deg - float(v) + 180.0) % 360.0 - 180.0) < 1e-6 for v in self.sim.views)

    def _station(self, category: str) -> _Station:
        if category not in self._stations:
            from pico_lab.sim.cell import InspectionCell
            from pico_lab.sim.defects import DefectSampler
            from pico_lab.sim.ik import ArmIK
            from pico_lab.sim.objects import template
            from pico_lab.sim.render import CellRenderer

            if self.sim is None:
                raise EnvError("sim_arm: call setup() before use")
            cell_cfg = self.sim.cell_config()
            wanted = [r for rig in self.rigs for r in rig.split("+")]
            extra = tuple(r for r in wanted if r not in cell_cfg.rigs)
            cell_cfg = dataclasses.replace(cell_cfg, rigs=tuple(dict.fromkeys(cell_cfg.rigs + extra)))
            try:
                cell = InspectionCell(template(category), cell_cfg)
            except KeyError as err:
                raise EnvError(f"sim_arm: cannot build a cell for category {category!r}: {err}") from err
            cell.settle_gripper()
            renderer = CellRenderer(cell, backend=self.sim.gl_backend)
            self._stations[category] = _Station(
                cell, renderer, ArmIK(cell), DefectSampler(cell, self.sim.defect_config())
            )
        return self._stations[category]

    def close(self) -> None:
        for station in self._stations.values():
            station.renderer.close()
        self._stations.clear()

    # ------------------------------------------------------------------ objects and lights
    def _object_rng(self, category: str, status: str, index: int, seed: int) -> np.random.Generator:
        from pico_lab.sim.dataset import object_rng

        return object_rng(self.object_seed + seed, category, status, index)

    def _make_object(
        self, station: _Station, category: str, status: str, index: int, seed: int, defect_type: str | None = None
    ):
        """Apply a deterministic new object (and its defect, for NG: of ``defect_type`` when given, else drawn as
        the data set draws it) to the station's cell."""
        from pico_lab.sim.defects import DefectPlacementError, apply_defects
        from pico_lab.sim.objects import template

        sim = self.sim
        rng = self._object_rng(category, status, index, seed)
        obj = template(category).instance(
            rng, sim.scale_jitter, sim.color_jitter, sim.grasp_yaw_deg, sim.grasp_tilt_deg,
            color_variants=sim.color_variants,
        )
        cell = station.cell
        try:
            cell.apply_object(obj)
        except ValueError as err:
            raise EnvError(f"sim_arm: object {category}/{status}/{index} cannot be mounted: {err}") from err
        station.renderer.upload_textures()
        defect = None
        if status == "NG":
            cell.set_arm_qpos(station.ik.ready_pose())
            for _ in range(sim.defect_retries):
                try:
                    defect = station.sampler.sample(rng, defect_type)
                    break
                except DefectPlacementError:
                    continue
            else:
                raise EnvError(f"sim_arm: no defect could be placed on {category}/NG/{index}")
            apply_defects(cell, [defect])
        return obj, defect

    @staticmethod
    def _set_lights(cell, rig: str) -> None:
        names = rig.split("+")
        missing = [n for n in names if n not in cell.index.rig_lights]
        if missing:
            raise EnvError(f"sim_arm: rig(s) {missing} are not compiled into this cell")
        cell.model.light_active[:] = 0
        for name in names:
            cell.model.light_active[cell.index.rig_lights[name]] = 1

    def _arm_tilt(self, pose: Pose) -> tuple[float, float]:
        grasp = np.degrees(self._object.grasp_tilt) if self._object is not None else np.zeros(2)
        return float(grasp[0] + pose.tilt_deg[0]), float(grasp[1] + pose.tilt_deg[1])

    def _solve(self, station: _Station, pose: Pose) -> np.ndarray:
        """Joint angles for ``pose`` (raises IKError / ValueError when unreachable)."""
        q = station.ik.solve_view(pose.angle_deg, self._arm_tilt(pose))
        low, high = station.cell.model.actuator_ctrlrange[station.cell.index.arm_actuators].T
        if np.any(q < low) or np.any(q > high):
            raise ValueError(f"joint targets {np.round(q, 3).tolist()} outside the actuator ranges")
        return q

    # ------------------------------------------------------------------ ground truth
    def _masks(self, station: _Station) -> tuple[np.ndarray, np.ndarray]:
        """(defect mask, foreground) from one segmentation render (occlusion-aware). The foreground is
        the object as it physically is (its parts and surface defects; a missing part is not there)."""
        from pico_lab.sim.cell import GROUP_GHOST

        cell = station.cell
        ids = station.renderer.geom_ids()
        m = cell.model
        ghosts = [g for g in cell.index.part_geoms if m.geom_group[g] == GROUP_GHOST]
        defect_ids = np.zeros(m.ngeom + 1, bool)
        defect_ids[cell.defect_geoms] = True
        defect_ids[ghosts] = True
        object_ids = np.zeros(m.ngeom + 1, bool)
        object_ids[cell.defect_geoms] = True
        object_ids[[g for g in cell.index.part_geoms if m.geom_group[g] != GROUP_GHOST]] = True
        defect = defect_ids[ids]
        if defect.sum() < self.sim.min_mask_pixels:  # the data set's rule: tiny slivers are no defect
            defect[:] = False
        return defect, object_ids[ids]

    def view_stats(self, station: _Station, label: int, split_shadows: bool = True) -> dict:
        """Ground-truth statistics of the current view under the active lights (:mod:`pico_lab.sim.well_lit`;
        a missing part's pixels count as well lit where the part itself would be)."""
        from pico_lab.sim.cell import GROUP_GHOST
        from pico_lab.sim.well_lit import lighting_stats, measure_view

        defect, obj = self._masks(station)
        m = station.cell.model
        missing = label and any(m.geom_group[g] == GROUP_GHOST for g in station.cell.index.part_geoms)
        _, lighting = measure_view(
            station.renderer, self.criteria.levels(), defect if missing else None, split_shadows
        )
        return lighting_stats(lighting, defect if label else None, obj)

    def _survey(self, station: _Station, rig: str, label: int) -> dict[str, dict]:
        """Ground-truth statistics at every candidate pose (arm placed directly: this is not an episode)."""
        from pico_lab.sim.ik import IKError

        per_pose = {}
        self._set_lights(station.cell, rig)
        for pose in self._poses:
            try:
                q = self._solve(station, pose)
            except (IKError, ValueError):
                continue
            station.cell.set_arm_qpos(q)
            per_pose[pose.key] = self.view_stats(station, label)
        return per_pose

    def _light(
        self, seed: int, category: str, label: int, index: int, rigs: list[str]
    ) -> tuple[str, np.random.Generator]:
        key = (seed, zlib.crc32(category.encode()), label, index)
        rng = np.random.default_rng(np.random.SeedSequence(entropy=20240, spawn_key=key))
        return rigs[int(rng.integers(len(rigs)))], rng

    def generate_cases(self, num_cases: int, seed: int) -> tuple[list[Case], dict]:
        """Survey new objects until ``num_cases`` hard cases are found, each kind to its quota
        (:func:`~pico_lab.active.hard_cases.kind_quotas`: half ``nuisance``, a quarter each ``hidden`` and
        ``washed_out``) and the defective ones to the data set's defect-type proportions
        (:func:`~pico_lab.active.hard_cases.type_quotas`: each object gets the most lacking type its class
        supports); ground truth only."""
        from pico_lab.sim.objects import template

        if self.sim is None:
            raise EnvError("sim_arm: call setup() before generating cases")
        search = HardCaseSearch(self.name, num_cases, self.criteria, ("placement_failed",))
        types = type_quotas(search.wanted[1], self.defect_type_shares)
        supported = {
            c: [t for t in self.sim.defect_config().types if t != "missing" or template(c).nominal().removal_groups()]
            for c in self.categories
        }
        unsupported = [t for t, n in types.items() if n and not any(t in kinds for kinds in supported.values())]
        if unsupported:
            raise EnvError(
                f"sim_arm: env.defect_type_shares asks for {unsupported} defects, which none of the classes "
                f"{self.categories} can have; give them a share of 0"
            )
        search.stats.update(type_quotas=types, type_source=self.type_source)
        stats = search.stats
        type_counts: dict[str, int] = {}
        budget = self.max_objects_per_case * max(num_cases, 1)
        i = 0
        while not search.complete and stats["surveyed"] < budget and (
            i < 2 * budget * len(self.categories)  # objects skipped for their class (no wanted type) end too
        ):
            category = self.categories[i % len(self.categories)]
            index = i // len(self.categories)
            i += 1
            for label, status in ((1, "NG"), (0, "Good")):
                kinds = search.lacking(label)
                if not kinds:
                    continue
                defect_type = None
                if label:
                    short = lacking_types(types, type_counts, supported[category])
                    if not short:
                        continue  # this class supports none of the types still wanted
                    defect_type = short[0]
                stats["surveyed"] += 1
                station = self._station(category)
                try:
                    self._object, _ = self._make_object(station, category, status, index, seed, defect_type)
                except EnvError:
                    stats["placement_failed"] += 1
                    continue
                rig, rng = self._light(seed, category, label, index, self.rigs)
                per_pose = self._survey(station, rig, label)
                hard = search.pick(per_pose, label, rng, kinds, status)
                if hard is None:
                    continue
                if label:
                    type_counts[defect_type] = type_counts.get(defect_type, 0) + 1
                search.add(
                    Case(
                        case_id="",
                        env=self.name,
                        category=category,
                        object=f"{status}/{index:04d}",
                        label=label,
                        initial_pose=next(p for p in self._poses if p.key == hard.pose_key),
                        rig=rig,
                        reason=hard.reason,
                        truth=hard.truth,
                        recipe={"status": status, "index": index, "seed": seed,
                                **({"defect_type": defect_type} if label else {})},
                        kind=hard.kind,
                        defect_type=defect_type or "",
                    )
                )
        return search.finish(
            lambda defective, normal, stats: (
                f"sim_arm: found only {defective} defective / {normal} normal hard cases after surveying "
                f"{stats['surveyed']} objects ({num_cases} wanted; {stats}); relax env.criteria or add env.rigs"
            ),
            types=type_counts,
        )

    def calibration_cases(self, num_cases: int, seed: int, rigs: list[str] | None) -> tuple[list[Case], dict]:
        """``num_cases`` new normal objects (seed namespace ``object_seed + seed``: pass a seed no test case
        uses), each under a light drawn from ``rigs`` (None: the case rigs) at a uniformly drawn reachable
        candidate pose — hard or not, as a normal object comes."""
        if self.sim is None:
            raise EnvError("sim_arm: call setup() before generating calibration cases")
        rigs = list(rigs or self.rigs)
        start, cases, i = time.perf_counter(), [], 0
        while len(cases) < num_cases and i < self.max_objects_per_case * max(num_cases, 1):
            category = self.categories[i % len(self.categories)]
            index = i // len(self.categories)
            i += 1
            station = self._station(category)
            try:
                self._object, _ = self._make_object(station, category, "Good", index, seed)
            except EnvError:
                continue
            rig, rng = self._light(seed, category, 0, index, rigs)
            per_pose = self._survey(station, rig, 0)
            if not per_pose:
                continue
            keys = sorted(per_pose)
            pose_key = keys[int(rng.integers(len(keys)))]
            cases.append(
                Case(
                    case_id=f"{self.name}-cal-{len(cases):04d}",
                    env=self.name,
                    category=category,
                    object=f"Good/{index:04d}",
                    label=0,
                    initial_pose=next(p for p in self._poses if p.key == pose_key),
                    rig=rig,
                    reason="calibration",
                    truth={"start": per_pose[pose_key], "poses": per_pose, "visible_poses": []},
                    recipe={"status": "Good", "index": index, "seed": seed},
                    kind="calibration",
                )
            )
        stats = {"surveyed": i, "rigs": rigs, "seconds": round(time.perf_counter() - start, 1)}
        return cases, stats

    def coverage_model(self) -> MeshCoverage:
        """Points on the class's nominal (defect-free) template, held at the pose the arm will give them."""
        from pico_lab.sim.ik import view_rotation
        from pico_lab.sim.objects import template

        station = self._station_now
        if station is None or self.case is None:
            raise EnvError("sim_arm: reset to a case before asking for its surface model")
        category = self.case.category
        if category not in self._surfaces:
            self._surfaces[category] = sample_parts(template(category).nominal().parts, self.surface_points)
        points, normals = self._surfaces[category]
        cell = station.cell
        mujoco.mj_forward(cell.model, cell.data)
        cam = cell.index.camera
        camera = PinholeCamera(
            cell.data.cam_xpos[cam].copy(), cell.data.cam_xmat[cam].reshape(3, 3).copy(),
            float(cell.model.cam_fovy[cam]), int(cell.cfg.image_size),
        )
        centre = np.asarray(cell.cfg.inspection_point, float)

        def object_frame(pose: Pose) -> tuple[np.ndarray, np.ndarray]:
            return view_rotation(pose.angle_deg, self._arm_tilt(pose)), centre

        return MeshCoverage(
            points, normals, object_frame, camera, self.criteria.glare_level, self.criteria.shadow_level
        )

    # ------------------------------------------------------------------ episode
    def _reset(self, case: Case) -> None:
        from pico_lab.sim.ik import IKError

        if self.sim is None:
            raise EnvError("sim_arm: call setup() before reset")
        recipe = case.recipe
        station = self._station(case.category)
        self._object, _ = self._make_object(  # older case files (no defect_type): the type drawn as then
            station, case.category, recipe["status"], int(recipe["index"]), int(recipe["seed"]),
            recipe.get("defect_type"),
        )
        cell = station.cell
        self._set_lights(cell, case.rig)
        try:
            q = self._solve(station, case.initial_pose)
        except (IKError, ValueError) as err:
            raise EnvError(
                f"sim_arm: case {case.case_id}: starting pose {case.initial_pose.label()} unreachable: {err}"
            ) from err
        cell.data.qvel[:] = 0.0
        cell.set_arm_qpos(q)
        cell.data.ctrl[cell.index.arm_actuators] = q
        cell.data.ctrl[cell.index.gripper_actuator] = cell.cfg.gripper_ctrl
        self._station_now = station
        for _ in range(int(self.hold_seconds / cell.model.opt.timestep)):
            mujoco.mj_step(cell.model, cell.data)
        self._start_state = _physics_state(cell)
        orientation, position = self._pose_error(case.initial_pose)
        if orientation > self.orientation_tolerance_deg or position > self.position_tolerance_mm:
            raise EnvError(
                f"sim_arm: case {case.case_id}: the object is not held at its starting pose after the "
                f"grasp settled (orientation error {orientation:.2f} deg, position error {position:.1f} mm)"
            )

    def _pose_error(self, pose: Pose) -> PoseError:
        """The held object's error vs ``pose``."""
        from pico_lab.sim.ik import view_rotation

        cell = self._station_now.cell
        position, rotation = cell.object_pose()
        target = view_rotation(pose.angle_deg, self._arm_tilt(pose))
        offset = np.linalg.norm(position - np.asarray(cell.cfg.inspection_point, float)) * 1e3
        return PoseError(rotation_error_deg(target, rotation), float(offset))

    def _render(self) -> Observation:
        station = self._station_now
        image = station.renderer.rgb()
        defect, foreground = self._masks(station)
        return Observation(self.pose, image, self.case.rig, defect if self.case.label else defect & False, foreground)

    def _capture(self) -> Observation:
        return self._render()

    def _capture_at(self, pose: Pose) -> Observation:
        """Render ``pose`` by placing the arm, then restore the physical state exactly (oracle only)."""
        from pico_lab.sim.ik import IKError

        station = self._station_now
        cell = station.cell
        try:
            q = self._solve(station, pose)
        except (IKError, ValueError) as err:
            raise EnvError(f"sim_arm: pose {pose.label()} unreachable: {err}") from err
        saved = _physics_state(cell)
        try:
            cell.set_arm_qpos(q)
            image = station.renderer.rgb()
            defect, foreground = self._masks(station)
        finally:
            _restore_physics(cell, saved)
        return Observation(pose, image, self.case.rig, defect if self.case.label else defect & False, foreground)

    def _move(self, pose: Pose) -> MoveReport:
        from pico_lab.sim.ik import IKError
        from pico_lab.sim.motion import drive_to

        station = self._station_now
        start = time.perf_counter()
        try:
            q = self._solve(station, pose)
        except (IKError, ValueError) as err:
            return MoveReport(pose, False, f"unreachable: {err}", timings={"ik": time.perf_counter() - start})
        iterations = station.ik.iterations
        planned = time.perf_counter()
        before = _physics_state(station.cell)
        _restore_physics(station.cell, self._start_state)  # every move from the start: views independent of the path
        result = drive_to(station.cell, q, self.move_seconds, self.joint_tolerance, self.speed_tolerance)
        done = time.perf_counter()
        orientation, position = self._pose_error(pose)
        report = MoveReport(
            pose,
            True,
            "",
            result.seconds,
            result.steps,
            orientation,
            position,
            iterations,
            {"ik": planned - start, "physics": done - planned},
        )
        problems = []
        if not result.settled:
            problems.append(
                f"not settled within {self.move_seconds:g} s (joint error {result.max_joint_error:.1e} "
                f"rad, speed {result.max_joint_speed:.1e} rad/s)"
            )
        if orientation > self.orientation_tolerance_deg:
            problems.append(f"orientation error {orientation:.2f} deg > {self.orientation_tolerance_deg:g}")
        if position > self.position_tolerance_mm:
            problems.append(f"position error {position:.1f} mm > {self.position_tolerance_mm:g}")
        if problems:
            report.ok, report.reason = False, "; ".join(problems)
            _restore_physics(station.cell, before)  # the arm stays at the pose it held
            return report
        return report

    @property
    def arm_q(self) -> np.ndarray:
        """Current arm joint angles (for tests and reports)."""
        return self._station_now.cell.arm_qpos()

    def held_pose_error(self) -> PoseError:
        """The held object's error vs the current pose."""
        return self._pose_error(self.pose)
