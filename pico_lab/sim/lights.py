"""The ten illumination rigs I01..I10 of the PiCo-Sim cell, and two adversarial rigs X01, X02.

M2AD (Cao et al., 2024) photographs every view under 10 illuminations. The exact rigs of the real
benchmark are not published, so these are designed to span the nuisances the PiCo paper (Sec. 1,
Sec. 4.5) names: soft and coloured fills from varying directions, hard shadow-casting spotlights,
a dim rig, and specular glare that can wash out part of the object. Positions are offsets from
the inspection point in world axes (x right, y away from the camera, z up); every light points at
the inspection point. Each rig has at most one shadow-casting light (one shadow pass per render).

X01 and X02 are never used to render a data set by default; they are the active cell's hard-case lights,
out of the training distribution by construction: X01 is I07's glare made harder (specular
8 instead of 3 on a brighter spot beside the camera, a second specular spot from the upper right, no fill
light), X02 is
I04/I05's hard shadow made harder (a grazing spot from behind the object's side, no fill and no ambient
light, so that cast shadows are black rather than dim).
"""

from __future__ import annotations

from dataclasses import dataclass, field


@dataclass(frozen=True)
class LightSpec:
    """One MuJoCo light: ``kind`` is ``spot`` or ``directional``; colours are linear RGB.

    Components above 1 are allowed: the glare rigs use a specular of 2.5-3 so that mirror
    highlights saturate the 8-bit image (a washed-out region, as a strong lamp does).
    """

    kind: str
    offset: tuple[float, float, float]
    diffuse: tuple[float, float, float]
    specular: tuple[float, float, float] = (0.3, 0.3, 0.3)
    ambient: tuple[float, float, float] = (0.0, 0.0, 0.0)
    castshadow: bool = False
    cutoff_deg: float = 45.0
    exponent: float = 1.0

    def __post_init__(self) -> None:
        if self.kind not in ("spot", "directional"):
            raise ValueError(f"light kind must be 'spot' or 'directional', got {self.kind!r}")


@dataclass(frozen=True)
class LightRig:
    name: str
    description: str
    lights: tuple[LightSpec, ...] = field(default_factory=tuple)


def _grey(v: float) -> tuple[float, float, float]:
    return (v, v, v)


LIGHT_RIGS: dict[str, LightRig] = {
    rig.name: rig
    for rig in (
        LightRig(
            "I01",
            "soft frontal fill from two directions, neutral white",
            (
                LightSpec("directional", (-0.5, -1.0, 0.6), _grey(0.55), _grey(0.2), _grey(0.22)),
                LightSpec("directional", (0.7, -1.0, 0.2), _grey(0.3), _grey(0.1)),
            ),
        ),
        LightRig(
            "I02",
            "warm key from the left, weak fill",
            (
                LightSpec("directional", (-1.0, -0.6, 0.5), (0.85, 0.66, 0.46), (0.3, 0.25, 0.2), (0.16, 0.13, 0.1)),
                LightSpec("directional", (0.8, -0.8, 0.1), _grey(0.12), _grey(0.0)),
            ),
        ),
        LightRig(
            "I03",
            "cool overhead light from the right",
            (LightSpec("directional", (0.8, -0.5, 1.0), (0.52, 0.62, 0.85), (0.3, 0.35, 0.4), (0.1, 0.12, 0.18)),),
        ),
        LightRig(
            "I04",
            "hard spotlight from the upper left: sharp cast shadows",
            (
                LightSpec("spot", (-0.32, -0.22, 0.30), _grey(1.0), _grey(0.4), _grey(0.1), True, 16.0, 2.0),
                LightSpec("directional", (0.6, -1.0, 0.0), _grey(0.1), _grey(0.0)),
            ),
        ),
        LightRig(
            "I05",
            "hard low spotlight from the right: long shadows",
            (LightSpec("spot", (0.40, -0.18, 0.10), (1.0, 0.95, 0.85), _grey(0.4), _grey(0.1), True, 16.0, 2.0),),
        ),
        LightRig(
            "I06",
            "hard top spotlight: the gripper and the object shade its top and sides",
            (
                LightSpec("spot", (0.03, -0.06, 0.45), _grey(1.0), _grey(0.3), _grey(0.12), True, 14.0, 1.0),
                LightSpec("directional", (0.0, -1.0, 0.2), _grey(0.12), _grey(0.0)),
            ),
        ),
        LightRig(
            "I07",
            "specular glare: a strong spot beside the camera makes mirror highlights that can wash out defects",
            (
                LightSpec("spot", (0.05, -0.34, 0.10), _grey(0.8), _grey(3.0), _grey(0.18), True, 14.0, 0.5),
                LightSpec("directional", (-0.6, -1.0, 0.4), _grey(0.2), _grey(0.0)),
            ),
        ),
        LightRig(
            "I08",
            "raking glare from the lower left: grazing highlights on side faces",
            (
                LightSpec("spot", (-0.33, -0.25, -0.02), _grey(0.8), _grey(2.5), _grey(0.1), True, 15.0, 0.5),
                LightSpec("directional", (0.5, -1.0, 0.5), _grey(0.15), _grey(0.0)),
            ),
        ),
        LightRig(
            "I09",
            "dim frontal light (under-exposed image)",
            (LightSpec("directional", (0.2, -1.0, 0.5), _grey(0.2), _grey(0.08), _grey(0.07)),),
        ),
        LightRig(
            "I10",
            "coloured mix: magenta spot from the left with a shadow, cyan fill from the right",
            (
                LightSpec("spot", (-0.30, -0.30, 0.18), (0.85, 0.42, 0.62), _grey(0.4), (0.08, 0.05, 0.07), True, 18.0),
                LightSpec("directional", (0.9, -0.6, 0.3), (0.25, 0.55, 0.65), _grey(0.1)),
            ),
        ),
        LightRig(
            "X01",
            "adversarial glare: a bright focused spot beside the camera with a very strong specular, no fill",
            (
                LightSpec("spot", (0.04, -0.36, 0.06), _grey(1.2), _grey(8.0), _grey(0.12), True, 12.0, 0.3),
                LightSpec("spot", (0.16, -0.30, 0.16), _grey(0.6), _grey(8.0), _grey(0.0), False, 14.0, 0.3),
            ),
        ),
        LightRig(
            "X02",
            "adversarial shadow: a grazing hard spot from behind the left side, no fill, no ambient",
            (LightSpec("spot", (-0.42, 0.12, 0.14), _grey(1.1), _grey(0.3), _grey(0.0), True, 14.0, 2.0),),
        ),
    )
}

ADVERSARIAL_RIGS = ("X01", "X02")


def rig(name: str) -> LightRig:
    """The rig called ``name`` (``I01``..``I10``); the error lists the known rigs."""
    if name not in LIGHT_RIGS:
        raise KeyError(f"unknown illumination rig {name!r}; known rigs: {', '.join(LIGHT_RIGS)}")
    return LIGHT_RIGS[name]
