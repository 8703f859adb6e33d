"""Defects of PiCo-Sim: geometry placed on the object's defect side, segmented for the masks.

Five types (M2AD's defects are scratches, dents/bumps, missing parts, stains and cracks):

``scratch``  a thin, light polyline of box segments that follows the surface (exposed substrate)
``crack``    a thin, dark, jagged polyline
``stain``    a flat, matte, discoloured ellipsoid patch
``bump``     a protruding ellipsoid in the host part's own material (visible by shading/silhouette)
``missing``  a removable part on the defect side is taken away (drawn only in the mask pass)

Every defect is anchored by casting a ray (``mujoco.mj_ray``) from outside the object towards it
along a direction in the +x hemisphere of the object frame (azimuth within ``side_azimuth_deg``),
so defects sit on one side and some turntable views cannot see them. Polylines are walked over
the surface by re-projecting each step with another ray along the local normal.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from pico_lab.sim.cell import GROUP_GHOST, GROUP_OBJECT, InspectionCell, set_bounds
from pico_lab.sim.geometry import axis_angle_matrix, frame_from_z, mat_to_quat

DEFECT_TYPES = ("scratch", "crack", "stain", "bump", "missing")


@dataclass(frozen=True)
class DefectConfig:
    """Defect sampling; lengths in millimetres, angles in degrees."""

    types: tuple[str, ...] = DEFECT_TYPES
    side_azimuth_deg: float = 60.0
    side_elevation_deg: tuple[float, float] = (-35.0, 35.0)
    scratch_length_mm: tuple[float, float] = (13.0, 22.0)
    scratch_width_mm: tuple[float, float] = (1.1, 1.7)
    crack_length_mm: tuple[float, float] = (14.0, 24.0)
    crack_width_mm: tuple[float, float] = (0.8, 1.2)
    stain_radius_mm: tuple[float, float] = (4.5, 7.5)
    bump_radius_mm: tuple[float, float] = (4.0, 6.5)
    bump_height_mm: tuple[float, float] = (1.8, 3.0)
    step_mm: float = 2.0
    max_tries: int = 60

    def __post_init__(self) -> None:
        bad = [t for t in self.types if t not in DEFECT_TYPES]
        if bad or not self.types:
            raise ValueError(f"defect types {list(self.types)}: each must be one of {DEFECT_TYPES}")


@dataclass
class SlotGeom:
    """One defect-slot geom: ``slot`` is ``segment`` (box) or ``blob`` (ellipsoid); object frame, metres."""

    slot: str
    size: np.ndarray
    pos: np.ndarray
    quat: np.ndarray
    material: str  # "line", "stain" or a material slot of the object ("body", ...)


@dataclass
class Defect:
    kind: str
    anchor: np.ndarray
    normal: np.ndarray
    host: str
    geoms: list[SlotGeom] = field(default_factory=list)
    ghost_parts: list[int] = field(default_factory=list)
    color: tuple[float, float, float] = (0.0, 0.0, 0.0)
    specular: tuple[float, float] = (0.3, 0.3)
    params: dict[str, float] = field(default_factory=dict)

    def metadata(self) -> dict:
        return {
            "type": self.kind,
            "host_part": self.host,
            "anchor_m": [round(float(v), 5) for v in self.anchor],
            "normal": [round(float(v), 4) for v in self.normal],
            "params": {k: round(float(v), 4) for k, v in self.params.items()},
        }


class DefectPlacementError(RuntimeError):
    """No valid surface point on the defect side was found."""


class DefectSampler:
    """Samples defects for objects of the cell's category (the object must be applied first)."""

    def __init__(self, cell: InspectionCell, cfg: DefectConfig | None = None) -> None:
        self.cell = cell
        self.cfg = cfg or DefectConfig()
        self._group_mask = np.zeros(6, np.uint8)
        self._group_mask[GROUP_OBJECT] = 1
        self._part_of_geom = {g: i for i, g in enumerate(cell.index.part_geoms)}

    # ------------------------------------------------------------------ rays (object frame)
    def _ray(self, origin: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray, int] | None:
        pos, rot = self.cell.object_pose()
        geomid = np.array([-1], np.int32)
        normal = np.zeros(3)
        world_dir = rot @ direction
        dist = mujoco.mj_ray(self.cell.model, self.cell.data, pos + rot @ origin, world_dir, self._group_mask, 1, -1,
                             geomid, normal)
        if dist < 0 or geomid[0] not in self._part_of_geom:
            return None
        hit = origin + direction * dist
        return hit, rot.T @ normal, int(geomid[0])

    def _faces_defect_side(self, normal: np.ndarray) -> bool:
        """The surface faces the +x side (and not the floor, which the camera never sees)."""
        if normal[2] < -0.25:
            return False
        horizontal = np.hypot(normal[0], normal[1])
        azimuth = np.degrees(np.arctan2(normal[1], normal[0]))
        return horizontal < 0.3 or abs(azimuth) <= self.cfg.side_azimuth_deg + 25.0

    def _surface_point(self, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, int]:
        cfg, parts = self.cfg, self.cell.instance.parts
        for _ in range(cfg.max_tries):
            az = np.radians(rng.uniform(-cfg.side_azimuth_deg, cfg.side_azimuth_deg))
            el = np.radians(rng.uniform(*cfg.side_elevation_deg))
            d = np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            hit = self._ray(d * 0.15, -d)
            if hit is None:
                continue
            point, normal, gid = hit
            part = parts[self._part_of_geom[gid]]
            if part.defectable and np.dot(normal, d) > 0.35 and self._faces_defect_side(normal):
                return point, normal, gid
        raise DefectPlacementError(
            f"no surface point on the defect side of a {self.cell.template.name} after {cfg.max_tries} rays"
        )

    def _walk(self, rng, start, normal, length, turn_deg) -> list[tuple[np.ndarray, np.ndarray]]:
        """Points along the surface from ``start``: steps of ``step_mm`` with random turns."""
        step = self.cfg.step_mm * 1e-3
        n_steps = min(len(self.cell.index.segment_geoms), max(2, int(round(length / step))))
        tangent = frame_from_z(normal, rng.normal(size=3))[:, 0]
        points = [(start, normal)]
        point, n = start, normal
        for _ in range(n_steps):
            tangent = axis_angle_matrix(n, np.radians(rng.uniform(-turn_deg, turn_deg))) @ tangent
            guess = point + tangent * step
            hit = self._ray(guess + n * 0.004, -n)
            if hit is None or np.dot(hit[1], n) < 0.5 or np.linalg.norm(hit[0] - point) > 2.5 * step:
                break  # walked off an edge: stop the line here
            point, n = hit[0], hit[1]
            tangent = tangent - np.dot(tangent, n) * n
            tangent /= np.linalg.norm(tangent)
            points.append((point, n))
        return points

    # ------------------------------------------------------------------ types
    def sample(self, rng: np.random.Generator, kind: str | None = None) -> Defect:
        """A random defect (type uniform over the configured types that this category supports)."""
        obj = self.cell.instance
        if obj is None:
            raise RuntimeError("apply an object to the cell before sampling defects")
        kinds = [t for t in self.cfg.types if t != "missing" or obj.removal_groups()]
        if kind is None:
            kind = kinds[int(rng.integers(len(kinds)))]
        elif kind not in kinds:
            raise ValueError(f"defect type {kind!r} is not available for {obj.category}; available: {kinds}")
        return getattr(self, f"_{kind}")(rng)

    def _host_color(self, gid: int) -> np.ndarray:
        part = self.cell.instance.parts[self._part_of_geom[gid]]
        return np.asarray(self.cell.instance.colors[part.material])

    def _line(self, rng, kind: str, length_mm, width_mm, turn_deg) -> Defect:
        cfg = self.cfg
        for _ in range(cfg.max_tries):
            start, normal, gid = self._surface_point(rng)
            length = rng.uniform(*length_mm) * 1e-3
            points = self._walk(rng, start, normal, length, turn_deg)
            if len(points) >= 4:
                break
        else:
            raise DefectPlacementError(f"could not walk a {kind} on a {self.cell.template.name}")
        width = rng.uniform(*width_mm) * 1e-3
        geoms = []
        for (a, na), (b, nb) in zip(points[:-1], points[1:]):
            n = (na + nb) / np.linalg.norm(na + nb)
            seg = b - a
            frame = frame_from_z(n, seg)
            half = np.array([np.linalg.norm(seg) / 2 + width / 2, width / 2, 0.00015])
            geoms.append(SlotGeom("segment", half, (a + b) / 2 + n * 0.00005, mat_to_quat(frame), "line"))
        host = self._host_color(gid)
        if kind == "scratch":
            color = 0.35 * host + 0.65 * np.array([0.86, 0.85, 0.82])
            specular = (0.7, 0.6)
        else:
            color = 0.2 * host
            specular = (0.1, 0.2)
        part = self.cell.instance.parts[self._part_of_geom[gid]].name
        params = {"length_mm": 1e3 * sum(np.linalg.norm(b[0] - a[0]) for a, b in zip(points[:-1], points[1:])),
                  "width_mm": width * 1e3, "segments": len(geoms)}
        return Defect(kind, start, normal, part, geoms, [], tuple(np.clip(color, 0, 1)), specular, params)

    def _scratch(self, rng) -> Defect:
        return self._line(rng, "scratch", self.cfg.scratch_length_mm, self.cfg.scratch_width_mm, 6.0)

    def _crack(self, rng) -> Defect:
        return self._line(rng, "crack", self.cfg.crack_length_mm, self.cfg.crack_width_mm, 38.0)

    def _sag(self, point: np.ndarray, normal: np.ndarray, frame: np.ndarray, r1: float, r2: float) -> float | None:
        """How far the surface drops below the tangent plane over a patch's rim (None: it leaves the surface)."""
        drops = []
        for angle in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            probe = point + frame[:, 0] * np.cos(angle) * r1 + frame[:, 1] * np.sin(angle) * r2
            hit = self._ray(probe + normal * 0.004, -normal)
            if hit is None or np.dot(hit[1], normal) < 0.6:
                return None
            drops.append(-np.dot(hit[0] - point, normal))
        sag = max(0.0, float(max(drops)))
        return sag if sag < 0.6 * min(r1, r2) and min(drops) > -0.001 else None

    def _patch(self, rng, radii_mm: tuple[float, float], same: bool):
        """A surface point, tangent frame, radii and sag for a patch that hugs the surface.

        Radii shrink (to half the configured minimum at most) on thin parts such as the ring.
        """
        for attempt in range(self.cfg.max_tries):
            point, normal, gid = self._surface_point(rng)
            shrink = max(0.5, 0.93 ** attempt)
            r1, r2 = rng.uniform(*radii_mm, size=2) * 1e-3 * shrink
            if same:
                r2 = r1
            frame = frame_from_z(normal, rng.normal(size=3))
            sag = self._sag(point, normal, frame, r1, r2)
            if sag is not None:
                return point, normal, gid, frame, r1, r2, sag
        raise DefectPlacementError(f"no room for a {radii_mm} mm patch on a {self.cell.template.name}")

    def _stain(self, rng) -> Defect:
        point, normal, gid, frame, r1, r2, sag = self._patch(rng, self.cfg.stain_radius_mm, same=False)
        palette = np.array([[0.28, 0.16, 0.07], [0.08, 0.08, 0.08], [0.5, 0.3, 0.1], [0.35, 0.4, 0.15]])
        color = 0.4 * self._host_color(gid) + 0.6 * palette[int(rng.integers(len(palette)))]
        # sunk by the sag so that its rim meets a curved surface; it rises 0.3 mm at the centre
        half = 0.0003 + sag
        geom = SlotGeom("blob", np.array([r1, r2, half]), point + normal * (0.0003 - half), mat_to_quat(frame), "stain")
        part = self.cell.instance.parts[self._part_of_geom[gid]].name
        return Defect("stain", point, normal, part, [geom], [], tuple(np.clip(color, 0, 1)), (0.05, 0.1),
                      {"radius_mm_a": r1 * 1e3, "radius_mm_b": r2 * 1e3})

    def _bump(self, rng) -> Defect:
        point, normal, gid, frame, radius, _, sag = self._patch(rng, self.cfg.bump_radius_mm, same=True)
        height = rng.uniform(*self.cfg.bump_height_mm) * 1e-3
        part = self.cell.instance.parts[self._part_of_geom[gid]]
        geom = SlotGeom("blob", np.array([radius, radius, height + sag]), point - normal * sag, mat_to_quat(frame),
                        part.material)
        return Defect("bump", point, normal, part.name, [geom], [], (0, 0, 0), (0, 0),
                      {"radius_mm": radius * 1e3, "height_mm": height * 1e3})

    def _missing(self, rng) -> Defect:
        obj = self.cell.instance
        groups = obj.removal_groups()
        group = groups[int(rng.integers(len(groups)))]
        ghosts = [i for i, p in enumerate(obj.parts) if p.removable == group]
        anchor = np.mean([obj.parts[i].pos for i in ghosts], axis=0)
        return Defect("missing", anchor, anchor / (np.linalg.norm(anchor) + 1e-9), group, [], ghosts)


def apply_defects(cell: InspectionCell, defects: list[Defect]) -> None:
    """Write defects into the cell's slots (after :meth:`InspectionCell.apply_object`)."""
    cell.park_defects()
    m, idx = cell.model, cell.index
    free = {"segment": list(idx.segment_geoms), "blob": list(idx.blob_geoms)}
    for defect in defects:
        for geom in defect.geoms:
            if not free[geom.slot]:
                raise ValueError(f"not enough {geom.slot} slots in the cell for the defects")
            gid = free[geom.slot].pop(0)
            m.geom_size[gid] = geom.size
            m.geom_pos[gid] = geom.pos
            m.geom_quat[gid] = geom.quat
            m.geom_group[gid] = GROUP_OBJECT
            if geom.material in idx.defect_materials:
                mid = idx.defect_materials[geom.material]
                m.mat_rgba[mid, :3] = defect.color
                m.mat_specular[mid], m.mat_shininess[mid] = defect.specular
            else:
                mid = idx.slot_materials[geom.material]
            m.geom_matid[gid] = mid
            set_bounds(m, gid)
        for part in defect.ghost_parts:
            m.geom_group[idx.part_geoms[part]] = GROUP_GHOST
    mujoco.mj_forward(m, cell.data)
