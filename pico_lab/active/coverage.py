"""Which part of the object's surface the robot has seen under reliable light (when evidence seeking stops).

The evidence-seeking loop needs two things no ground truth enters into:

- a **surface model**: elements of the object's surface and which of them a candidate pose would show —
  from the class's defect-free geometry and the object's known pose (sim arm: :class:`MeshCoverage`,
  points on the template's primitives projected through the inspection camera with a z-buffer), or,
  without geometry (replay), bins of the object's azimuth that face the camera (:class:`AngularCoverage`);
- **reliable pixels** of an observed image: on the object's silhouette (``foreground``), neither saturated
  (every channel >= ``glare_level``: washed out by glare) nor in deep shadow (luma <= ``shadow_level``).

:class:`CoverageTracker` keeps, per case, the elements seen under reliable light so far; ``gain(pose)``
is how many reachable elements a pose would show that are not yet reliably seen (the next-best-view
objective) and ``fraction()`` the share of reachable elements reliably seen (the stop rule).
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections.abc import Callable, Sequence

import numpy as np

from pico_lab.active.hard_cases import LUMA
from pico_lab.active.poses import Pose


def reliable_pixels(image: np.ndarray, glare_level: int = 245, shadow_level: int = 35) -> np.ndarray:
    """(H, W) bool: pixels neither washed out by glare nor lost in deep shadow."""
    if image.ndim != 3 or image.shape[2] != 3:
        raise ValueError(f"reliable_pixels expects an (H, W, 3) RGB image, got {image.shape}")
    glare = image.min(axis=2) >= glare_level
    luma = image.astype(np.float32) @ LUMA
    return ~glare & (luma > shadow_level)


def foreground_from_background(image: np.ndarray, background: np.ndarray, threshold: float = 25.0) -> np.ndarray:
    """(H, W) bool: pixels whose largest channel difference to an image of the empty cell exceeds ``threshold``."""
    if image.shape != background.shape:
        raise ValueError(f"foreground: image {image.shape} and background {background.shape} differ in size")
    return np.abs(image.astype(np.int16) - background.astype(np.int16)).max(axis=2) > threshold


class CoverageModel(ABC):
    """Surface elements, which a pose shows, and which an observation shows reliably."""

    size: int  # number of elements

    @abstractmethod
    def visible(self, pose: Pose) -> np.ndarray:
        """(size,) bool: the elements the camera would see at ``pose`` (geometry only)."""

    @abstractmethod
    def reliable(self, pose: Pose, image: np.ndarray, foreground: np.ndarray | None) -> np.ndarray:
        """(size,) bool: the elements ``image`` (taken at ``pose``) shows under reliable light."""


# ---------------------------------------------------------------------------------------- geometry
def _quat_matrix(q: Sequence[float]) -> np.ndarray:
    w, x, y, z = (float(v) for v in q)
    n = math.sqrt(w * w + x * x + y * y + z * z) or 1.0
    w, x, y, z = w / n, x / n, y / n, z / n
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    v = rng.normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def primitive_area(kind: str, size: Sequence[float]) -> float:
    """Surface area of a MuJoCo primitive (``size`` in MuJoCo's semantics; ellipsoid by Thomsen's formula)."""
    a, b, c = (list(size) + [0.0, 0.0])[:3]
    if kind == "box":
        return 8.0 * (a * b + b * c + a * c)
    if kind == "sphere":
        return 4.0 * math.pi * a * a
    if kind == "cylinder":
        return 2.0 * math.pi * a * (a + 2.0 * b)
    if kind == "capsule":
        return 4.0 * math.pi * a * a + 4.0 * math.pi * a * b
    if kind == "ellipsoid":
        p = 1.6075
        return 4.0 * math.pi * (((a * b) ** p + (a * c) ** p + (b * c) ** p) / 3.0) ** (1.0 / p)
    raise ValueError(f"unknown primitive {kind!r}")


def sample_primitive(
    kind: str, size: Sequence[float], n: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray]:
    """(points, outward normals), (n, 3) each, on a primitive's surface in its own frame."""
    a, b, c = (list(size) + [0.0, 0.0])[:3]
    if kind == "box":
        half = np.array([a, b, c])
        areas = np.array([b * c, b * c, a * c, a * c, a * b, a * b])
        faces = rng.choice(6, size=n, p=areas / areas.sum())
        points = rng.uniform(-1.0, 1.0, size=(n, 3)) * half
        normals = np.zeros((n, 3))
        axis, sign = faces // 2, np.where(faces % 2 == 0, 1.0, -1.0)
        points[np.arange(n), axis] = sign * half[axis]
        normals[np.arange(n), axis] = sign
        return points, normals
    if kind in ("sphere", "ellipsoid"):
        d = _unit(rng, n)
        axes = np.array([a, a, a]) if kind == "sphere" else np.array([a, b, c])
        points = d * axes
        normals = points / axes**2
        return points, normals / np.linalg.norm(normals, axis=1, keepdims=True)
    if kind in ("cylinder", "capsule"):
        r, h = a, b
        side = 2.0 * math.pi * r * 2.0 * h
        ends = 2.0 * math.pi * r * r if kind == "cylinder" else 4.0 * math.pi * r * r
        on_side = rng.uniform(size=n) < side / (side + ends)
        points, normals = np.zeros((n, 3)), np.zeros((n, 3))
        k = int(on_side.sum())
        theta = rng.uniform(0.0, 2.0 * math.pi, size=k)
        normals[on_side] = np.stack([np.cos(theta), np.sin(theta), np.zeros(k)], axis=1)
        points[on_side] = normals[on_side] * r
        points[on_side, 2] = rng.uniform(-h, h, size=k)
        m = n - k
        if kind == "cylinder":
            top = rng.uniform(size=m) < 0.5
            radius, phi = r * np.sqrt(rng.uniform(size=m)), rng.uniform(0.0, 2.0 * math.pi, size=m)
            points[~on_side] = np.stack([radius * np.cos(phi), radius * np.sin(phi), np.where(top, h, -h)], axis=1)
            normals[~on_side] = np.stack([np.zeros(m), np.zeros(m), np.where(top, 1.0, -1.0)], axis=1)
        else:
            d = _unit(rng, m)
            normals[~on_side] = d
            points[~on_side] = d * r + np.where(d[:, 2:3] >= 0, 1.0, -1.0) * np.array([0.0, 0.0, h])
        return points, normals
    raise ValueError(f"unknown primitive {kind!r}")


def sample_parts(
    parts: Sequence, total: int = 1500, seed: int = 0, min_per_part: int = 8
) -> tuple[np.ndarray, np.ndarray]:
    """Points and normals on a set of :class:`~pico_lab.sim.objects.Part` (object frame), by area."""
    rng = np.random.default_rng(seed)
    areas = np.array([primitive_area(p.kind, p.size) for p in parts])
    counts = np.maximum(min_per_part, np.round(total * areas / areas.sum()).astype(int))
    points, normals = [], []
    for part, n in zip(parts, counts):
        p, nrm = sample_primitive(part.kind, part.size, int(n), rng)
        rotation = _quat_matrix(part.quat)
        points.append(p @ rotation.T + np.asarray(part.pos, float))
        normals.append(nrm @ rotation.T)
    return np.concatenate(points), np.concatenate(normals)


class PinholeCamera:
    """A MuJoCo camera (looks along its −z, y up) rendering ``size`` × ``size`` images, row 0 at the top."""

    def __init__(self, position: np.ndarray, rotation: np.ndarray, fovy_deg: float, size: int) -> None:
        self.position = np.asarray(position, float)
        self.rotation = np.asarray(rotation, float).reshape(3, 3)  # columns: the camera's x, y, z in world axes
        self.size = int(size)
        self.focal = (self.size / 2.0) / math.tan(math.radians(fovy_deg) / 2.0)

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 2) pixel (column, row) and (N,) depth in front of the camera of world ``points``."""
        local = (points - self.position) @ self.rotation
        depth = -local[:, 2]
        safe = np.where(depth > 1e-9, depth, np.nan)
        u = self.size / 2.0 + self.focal * local[:, 0] / safe
        v = self.size / 2.0 - self.focal * local[:, 1] / safe
        return np.stack([u, v], axis=1), depth


class MeshCoverage(CoverageModel):
    """Points on the class's defect-free geometry; a pose shows those facing the camera and in front in a
    z-buffer of ``bin_pixels`` bins (depth tolerance ``depth_tolerance`` m). ``object_frame(pose)`` gives the
    object's world rotation and position at ``pose`` (its known pose: where the arm will hold it)."""

    def __init__(
        self,
        points: np.ndarray,
        normals: np.ndarray,
        object_frame: Callable[[Pose], tuple[np.ndarray, np.ndarray]],
        camera: PinholeCamera,
        glare_level: int = 245,
        shadow_level: int = 35,
        bin_pixels: int = 3,
        depth_tolerance: float = 0.002,
    ) -> None:
        self.points, self.normals = np.asarray(points, float), np.asarray(normals, float)
        self.size = len(self.points)
        self.object_frame, self.camera = object_frame, camera
        self.glare_level, self.shadow_level = glare_level, shadow_level
        self.bin_pixels, self.depth_tolerance = int(bin_pixels), float(depth_tolerance)
        self._cache: dict[Pose, tuple[np.ndarray, np.ndarray]] = {}

    def _view(self, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
        """(visible (N,) bool, pixel (N, 2) int) at ``pose``."""
        if pose not in self._cache:
            rotation, position = self.object_frame(pose)
            world = self.points @ np.asarray(rotation).T + np.asarray(position)
            normals = self.normals @ np.asarray(rotation).T
            uv, depth = self.camera.project(world)
            facing = np.einsum("ij,ij->i", normals, self.camera.position - world) > 0
            inside = np.isfinite(uv).all(axis=1) & (uv >= 0).all(axis=1) & (uv < self.camera.size).all(axis=1)
            candidate = facing & inside & (depth > 0)
            pixel = np.zeros((self.size, 2), int)
            pixel[inside] = np.floor(uv[inside]).astype(int)
            bins = self.camera.size // self.bin_pixels + 1
            cell = (pixel[:, 1] // self.bin_pixels) * bins + pixel[:, 0] // self.bin_pixels
            nearest = np.full(bins * bins, np.inf)
            np.minimum.at(nearest, cell[candidate], depth[candidate])
            visible = candidate & (depth <= nearest[cell] + self.depth_tolerance)
            self._cache[pose] = (visible, pixel)
        return self._cache[pose]

    def visible(self, pose: Pose) -> np.ndarray:
        return self._view(pose)[0].copy()

    def reliable(self, pose: Pose, image: np.ndarray, foreground: np.ndarray | None) -> np.ndarray:
        visible, pixel = self._view(pose)
        ok = reliable_pixels(image, self.glare_level, self.shadow_level)
        if foreground is not None:
            ok &= foreground
        out = np.zeros(self.size, bool)
        rows, cols = pixel[visible, 1], pixel[visible, 0]
        out[visible] = ok[rows, cols]
        return out


class AngularCoverage(CoverageModel):
    """Without geometry: ``bins`` azimuth bins of the object; a pose at turntable angle a shows the bins
    within ``half_width_deg`` of it, drawn at image column cx + r sin(phi) of the foreground's extent
    (a cylinder seen from the side). A bin is reliably seen when at least ``min_reliable`` of the
    foreground pixels in its column band are reliable."""

    def __init__(
        self,
        bins: int = 36,
        half_width_deg: float = 75.0,
        glare_level: int = 245,
        shadow_level: int = 35,
        min_reliable: float = 0.5,
    ) -> None:
        self.size = int(bins)
        self.angles = np.arange(self.size) * 360.0 / self.size
        self.half_width_deg = float(half_width_deg)
        self.glare_level, self.shadow_level, self.min_reliable = glare_level, shadow_level, float(min_reliable)

    def _phi(self, pose: Pose) -> np.ndarray:
        return np.array([((b - pose.angle_deg + 180.0) % 360.0) - 180.0 for b in self.angles])

    def visible(self, pose: Pose) -> np.ndarray:
        return np.abs(self._phi(pose)) < self.half_width_deg

    def reliable(self, pose: Pose, image: np.ndarray, foreground: np.ndarray | None) -> np.ndarray:
        ok = reliable_pixels(image, self.glare_level, self.shadow_level)
        region = foreground if foreground is not None and foreground.any() else np.ones(ok.shape, bool)
        columns = np.flatnonzero(region.any(axis=0))
        x0, x1 = columns.min(), columns.max()
        centre, radius = (x0 + x1) / 2.0, max((x1 - x0) / 2.0, 1.0)
        band = max(1.0, radius * math.sin(math.radians(180.0 / self.size)))
        out = np.zeros(self.size, bool)
        for i, phi in enumerate(self._phi(pose)):
            if abs(phi) >= self.half_width_deg:
                continue
            x = centre + radius * math.sin(math.radians(phi))
            lo, hi = int(max(x0, math.floor(x - band))), int(min(x1, math.ceil(x + band)))
            cols = region[:, lo : hi + 1]
            if cols.sum():
                out[i] = ok[:, lo : hi + 1][cols].mean() >= self.min_reliable
        return out


class CoverageTracker:
    """Per case: the elements reliably seen so far among those some candidate pose can show."""

    def __init__(self, model: CoverageModel, candidates: Sequence[Pose]) -> None:
        self.model = model
        self.reachable = np.zeros(model.size, bool)
        for pose in candidates:
            self.reachable |= model.visible(pose)
        self.seen = np.zeros(model.size, bool)

    def update(self, pose: Pose, image: np.ndarray, foreground: np.ndarray | None) -> None:
        self.seen |= self.model.reliable(pose, image, foreground) & self.reachable

    def gain(self, pose: Pose) -> int:
        """Reachable elements ``pose`` would show that are not yet reliably seen."""
        return int((self.model.visible(pose) & self.reachable & ~self.seen).sum())

    def fraction(self) -> float:
        total = int(self.reachable.sum())
        return float((self.seen & self.reachable).sum() / total) if total else 1.0

