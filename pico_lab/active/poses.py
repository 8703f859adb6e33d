"""Object poses at the inspection point and the pose range a model was trained on.

A pose is what M2AD's turntable and PiCo-Sim's arm vary: the turntable angle (view ``A030`` is
30 degrees) and a small tilt about the object's x and y axes (degrees). Candidate poses of the
active loop stay inside the trained range (a model judges only poses it has seen): the capture views and the
interpolations between neighbouring capture views, with tilts no larger than the training jitter.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from dataclasses import dataclass


@dataclass(frozen=True)
class Pose:
    """Turntable angle in [0, 360) and tilt (about x, about y), degrees, rounded to 1e-3."""

    angle_deg: float
    tilt_deg: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if len(self.tilt_deg) != 2:
            raise ValueError(f"a pose tilt is [about_x, about_y] in degrees, got {self.tilt_deg!r}")
        object.__setattr__(self, "angle_deg", round(float(self.angle_deg) % 360.0, 3) % 360.0)
        object.__setattr__(self, "tilt_deg", (round(float(self.tilt_deg[0]), 3), round(float(self.tilt_deg[1]), 3)))

    @property
    def view(self) -> str:
        """M2AD view name (``A030``) of the angle, rounded to the degree."""
        return f"A{int(round(self.angle_deg)) % 360:03d}"

    @property
    def key(self) -> str:
        """Compact string key (JSON-friendly): ``30`` or ``30@1.5,-1``."""
        tilt = "" if self.tilt_deg == (0.0, 0.0) else f"@{self.tilt_deg[0]:g},{self.tilt_deg[1]:g}"
        return f"{self.angle_deg:g}{tilt}"

    def label(self) -> str:
        tilt = "" if self.tilt_deg == (0.0, 0.0) else f" tilt({self.tilt_deg[0]:g},{self.tilt_deg[1]:g})"
        return f"{self.angle_deg:g}°{tilt}"

    def to_dict(self) -> dict:
        return {"angle_deg": self.angle_deg, "tilt_deg": list(self.tilt_deg)}

    @classmethod
    def from_dict(cls, values: dict) -> Pose:
        return cls(float(values["angle_deg"]), tuple(values.get("tilt_deg", (0.0, 0.0))))

    @classmethod
    def from_view(cls, view: str) -> Pose:
        """``A030`` -> Pose(30)."""
        if len(view) != 4 or view[0] != "A" or not view[1:].isdigit():
            raise ValueError(f"view name {view!r} does not parse; expected A<3 digits>, e.g. A030")
        return cls(float(view[1:]))


def angle_difference(a: float, b: float) -> float:
    """Smallest absolute difference of two angles in degrees (0..180)."""
    d = abs(a - b) % 360.0
    return min(d, 360.0 - d)


def pose_distance(a: Pose, b: Pose) -> float:
    """Degrees: sqrt(turntable difference^2 + tilt difference^2)."""
    dt = math.hypot(a.tilt_deg[0] - b.tilt_deg[0], a.tilt_deg[1] - b.tilt_deg[1])
    return math.hypot(angle_difference(a.angle_deg, b.angle_deg), dt)


def trained_arcs(views: Sequence[float]) -> list[tuple[float, float]]:
    """Arcs (start, length) between neighbouring capture angles that count as the trained range.

    Neighbours are consecutive sorted angles; the wrap-around gap joins the range only when it is
    no longer than the largest inner gap (a full turntable circle such as A000..A330).
    """
    angles = sorted({float(v) % 360.0 for v in views})
    if len(angles) < 2:
        return []
    arcs = [(a, b - a) for a, b in zip(angles[:-1], angles[1:])]
    wrap = 360.0 - angles[-1] + angles[0]
    if wrap <= max(length for _, length in arcs) + 1e-9:
        arcs.append((angles[-1], wrap))
    return arcs


def in_trained_range(angle: float, views: Sequence[float]) -> bool:
    angle = float(angle) % 360.0
    if any(angle_difference(angle, v) < 1e-6 for v in views):
        return True
    return any((angle - start) % 360.0 <= length + 1e-9 for start, length in trained_arcs(views))


def interpolated_angles(views: Sequence[float], per_gap: int = 1) -> list[float]:
    """The capture angles and ``per_gap`` evenly spaced angles inside each trained arc."""
    out = {float(v) % 360.0 for v in views}
    for start, length in trained_arcs(views):
        for k in range(1, per_gap + 1):
            out.add(round((start + length * k / (per_gap + 1)) % 360.0, 3))
    return sorted(out)


def candidate_poses(
    views: Sequence[float],
    angles: Iterable[float] | None = None,
    tilts: Iterable[Sequence[float]] = ((0.0, 0.0),),
    per_gap: int = 1,
    max_tilt_deg: float = math.inf,
    where: str = "env",
) -> list[Pose]:
    """Candidate poses inside the trained range; explicit ``angles`` outside it are an error."""
    views = [float(v) for v in views]
    if angles is None:
        chosen = interpolated_angles(views, per_gap)
    else:
        chosen = [float(a) % 360.0 for a in angles]
        outside = [a for a in chosen if not in_trained_range(a, views)]
        if outside:
            raise ValueError(
                f"{where}.angles {outside} lie outside the pose range the model was trained on "
                f"(capture views {sorted(views)} and the arcs between them)"
            )
    tilt_list = [tuple(float(t) for t in tilt) for tilt in tilts]
    bad = [t for t in tilt_list if len(t) != 2 or max(abs(t[0]), abs(t[1])) > max_tilt_deg]
    if bad:
        raise ValueError(
            f"{where}.tilts {bad}: each is [about_x, about_y] with |tilt| <= {max_tilt_deg:g} degrees "
            "(the training jitter)"
        )
    poses = [Pose(a, t) for a in chosen for t in tilt_list]
    if not poses:
        raise ValueError(f"{where}: no candidate poses (views {views}, angles {angles})")
    return list(dict.fromkeys(poses))
