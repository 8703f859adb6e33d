"""Procedural object categories of PiCo-Sim, built from MuJoCo primitives.

The ten categories carry M2AD's class names (Bird, Car, Cube, Dice, Doll, Holder, Motor, Ring,
Teapot, Tube); the shapes are simple composites, not replicas. Each category is a template with
a fixed list of parts; an object instance jitters the template's parameters, overall scale,
colours, specularity, surface texture and its placement in the gripper (per-object normal
variation). Part counts and order never change within a category, so one compiled model per
category serves all its objects (the renderer only re-uploads textures).

Conventions: object frame z is up, +x is the *defect side* (defects are placed only on the
hemisphere around +x, so some turntable views do not see them). Lengths in the templates are in
millimetres; :meth:`ObjectTemplate.instance` converts to metres. ``top`` is the height of the
point on the z axis where the gripper's mounting stud meets the object.
"""

from __future__ import annotations

import colorsys
from dataclasses import dataclass, field, replace

import numpy as np

from pico_lab.sim.geometry import axis_angle_matrix, mat_to_quat, quat_axis_to
from pico_lab.sim.textures import TextureStyle, make_cube_texture

PRIMITIVES = ("box", "sphere", "cylinder", "capsule", "ellipsoid")
MATERIAL_SLOTS = ("body", "accent", "dark", "metal")


@dataclass(frozen=True)
class Part:
    """One primitive: MuJoCo ``size`` semantics (half sizes; cylinder/capsule: radius, half-length)."""

    name: str
    kind: str
    size: tuple[float, float, float]
    pos: tuple[float, float, float]
    quat: tuple[float, float, float, float] = (1.0, 0.0, 0.0, 0.0)
    material: str = "body"
    removable: str | None = None  # name of the removal group ("missing part" defect)
    defectable: bool = True  # surface defects may be placed on it

    def __post_init__(self) -> None:
        if self.kind not in PRIMITIVES:
            raise ValueError(f"part {self.name}: kind must be one of {PRIMITIVES}, got {self.kind!r}")
        if self.material not in MATERIAL_SLOTS:
            raise ValueError(f"part {self.name}: material must be one of {MATERIAL_SLOTS}, got {self.material!r}")

    def scaled(self, factor: float) -> Part:
        return replace(
            self,
            size=tuple(float(s) * factor for s in self.size),
            pos=tuple(float(p) * factor for p in self.pos),
        )


@dataclass(frozen=True)
class SlotLook:
    """Base appearance of one material slot: candidate colours and specular response."""

    colors: tuple[tuple[float, float, float], ...]
    specular: float = 0.3
    shininess: float = 0.4


@dataclass
class ObjectInstance:
    """One concrete object: parts in metres, per-slot colours, the body texture, grasp jitter."""

    category: str
    parts: list[Part]
    top: float
    colors: dict[str, tuple[float, float, float]]
    specular: dict[str, tuple[float, float]]
    texture: np.ndarray
    grasp_yaw: float
    grasp_tilt: tuple[float, float]
    params: dict[str, float] = field(default_factory=dict)

    def removal_groups(self) -> list[str]:
        """Removal groups whose parts lie on the defect side (+x)."""
        groups = {p.removable for p in self.parts if p.removable and p.pos[0] > 0}
        return sorted(groups)

    def metadata(self) -> dict:
        return {
            "params": {k: round(v, 5) for k, v in self.params.items()},
            "colors": {k: [round(c, 4) for c in v] for k, v in self.colors.items()},
            "specular": {k: [round(c, 4) for c in v] for k, v in self.specular.items()},
            "grasp_yaw_deg": round(float(np.degrees(self.grasp_yaw)), 3),
            "grasp_tilt_deg": [round(float(np.degrees(t)), 3) for t in self.grasp_tilt],
        }


class ObjectTemplate:
    """A category: parameter ranges (mm), parts from parameters, and the look of its materials."""

    name: str = ""
    params: dict[str, tuple[float, float]] = {}
    looks: dict[str, SlotLook] = {}
    texture_style: TextureStyle = TextureStyle()

    def parts(self, p: dict[str, float]) -> tuple[list[Part], float]:  # pragma: no cover - abstract
        """Parts (in mm) and the stud height ``top`` for parameters ``p``."""
        raise NotImplementedError

    def harmonize(self, colors: dict[str, tuple[float, float, float]]) -> dict[str, tuple[float, float, float]]:
        """Adjust sampled slot colours that must relate to each other (default: unchanged)."""
        return colors

    def nominal(self) -> ObjectInstance:
        """The mid-range object: what the category's compiled model starts from."""
        return self.instance(None)

    def instance(
        self,
        rng: np.random.Generator | None,
        scale_jitter: float = 0.06,
        color_jitter: float = 0.08,
        grasp_yaw_deg: float = 6.0,
        grasp_tilt_deg: float = 4.0,
        texture_size: int = 128,
        color_variants: int | None = 1,
    ) -> ObjectInstance:
        """Sample an object (``rng=None``: the nominal one, no jitter).

        ``color_variants``: how many of each slot's palette colours objects are drawn from (1: one
        product colour per class, varied only by ``color_jitter``; ``None``: the whole palette).
        """
        if rng is None:
            p = {k: (lo + hi) / 2 for k, (lo, hi) in self.params.items()}
            scale = 1.0
        else:
            p = {k: float(rng.uniform(lo, hi)) for k, (lo, hi) in self.params.items()}
            scale = float(rng.uniform(1 - scale_jitter, 1 + scale_jitter))
        parts_mm, top_mm = self.parts(p)
        factor = scale * 1e-3
        parts = [part.scaled(factor) for part in parts_mm]
        colors, specular = {}, {}
        for slot in MATERIAL_SLOTS:
            look = self.looks.get(slot, _DEFAULT_LOOKS[slot])
            if rng is None:
                base = look.colors[0]
                colors[slot] = tuple(float(c) for c in base)
                specular[slot] = (look.specular, look.shininess)
            else:
                palette = look.colors[:color_variants] if color_variants else look.colors
                base = palette[int(rng.integers(len(palette)))]
                colors[slot] = _jitter_color(rng, base, color_jitter)
                specular[slot] = (
                    float(np.clip(look.specular + rng.uniform(-0.1, 0.1), 0.0, 1.0)),
                    float(np.clip(look.shininess + rng.uniform(-0.1, 0.1), 0.05, 1.0)),
                )
        colors = self.harmonize(colors)
        tex_rng = rng if rng is not None else np.random.default_rng(0)
        texture = make_cube_texture(tex_rng, self.texture_style, np.asarray(colors["body"]), texture_size)
        if rng is None:
            yaw, tilt = 0.0, (0.0, 0.0)
        else:
            yaw = float(np.radians(rng.uniform(-grasp_yaw_deg, grasp_yaw_deg)))
            tilt = tuple(float(np.radians(t)) for t in rng.uniform(-grasp_tilt_deg, grasp_tilt_deg, size=2))
        params = dict(p, scale=scale)
        return ObjectInstance(self.name, parts, top_mm * factor, colors, specular, texture, yaw, tilt, params)


def _jitter_color(rng: np.random.Generator, rgb: tuple[float, float, float], amount: float) -> tuple:
    h, s, v = colorsys.rgb_to_hsv(*rgb)
    h = (h + rng.uniform(-amount, amount) * 0.4) % 1.0
    s = float(np.clip(s + rng.uniform(-amount, amount), 0.0, 1.0))
    v = float(np.clip(v + rng.uniform(-amount, amount), 0.05, 1.0))
    return tuple(float(c) for c in colorsys.hsv_to_rgb(h, s, v))


_DEFAULT_LOOKS = {
    "body": SlotLook(((0.6, 0.6, 0.6),)),
    "accent": SlotLook(((0.8, 0.55, 0.15),), 0.4, 0.5),
    "dark": SlotLook(((0.08, 0.08, 0.09),), 0.3, 0.4),
    "metal": SlotLook(((0.72, 0.73, 0.75),), 0.9, 0.8),
}


def _q(axis: str, direction) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in quat_axis_to(axis, np.asarray(direction, float)))


def _qrot(axis, angle_deg: float) -> tuple[float, float, float, float]:
    return tuple(float(v) for v in mat_to_quat(axis_angle_matrix(axis, np.radians(angle_deg))))


def _capsule_between(name: str, a, b, radius: float, **kw) -> Part:
    a, b = np.asarray(a, float), np.asarray(b, float)
    mid, vec = (a + b) / 2, b - a
    return Part(name, "capsule", (radius, np.linalg.norm(vec) / 2, 0.0), tuple(mid), _q("z", vec), **kw)


class Cube(ObjectTemplate):
    name = "Cube"
    params = {"half": (25.0, 29.0)}
    looks = {"body": SlotLook(((0.75, 0.42, 0.3), (0.55, 0.6, 0.68), (0.7, 0.66, 0.55)), 0.45, 0.45)}
    texture_style = TextureStyle("brick", 0.7, 0.12, 5)

    def parts(self, p):
        h = p["half"]
        return [Part("cube", "box", (h, h, h), (0, 0, 0))], h


class Dice(ObjectTemplate):
    name = "Dice"
    params = {"half": (23.0, 26.0), "pip": (3.4, 4.2)}
    looks = {
        "body": SlotLook(((0.92, 0.9, 0.84), (0.85, 0.2, 0.2), (0.2, 0.45, 0.8)), 0.6, 0.7),
        "dark": SlotLook(((0.05, 0.05, 0.06), (0.95, 0.95, 0.95)), 0.3, 0.4),
    }
    texture_style = TextureStyle(None, 0.0, 0.05, 4)

    def harmonize(self, colors):
        """Pips contrast with the body: dark pips on a light die, light pips on a dark one."""
        luminance = float(np.dot(colors["body"], (0.2126, 0.7152, 0.0722)))
        pip = np.asarray(colors["dark"])
        if (luminance > 0.45) == (float(np.dot(pip, (0.2126, 0.7152, 0.0722))) > 0.45):
            pip = 1.0 - pip
        return {**colors, "dark": tuple(float(c) for c in pip)}

    LAYOUT = {
        1: [(0, 0)],
        2: [(-1, -1), (1, 1)],
        3: [(-1, -1), (0, 0), (1, 1)],
        4: [(-1, -1), (-1, 1), (1, -1), (1, 1)],
        5: [(-1, -1), (-1, 1), (0, 0), (1, -1), (1, 1)],
        6: [(-1, -1), (-1, 0), (-1, 1), (1, -1), (1, 0), (1, 1)],
    }
    # face normal, in-plane axes, pip count (opposite faces sum to 7)
    FACES = (
        ((1, 0, 0), (0, 1, 0), (0, 0, 1), 4),
        ((-1, 0, 0), (0, 1, 0), (0, 0, 1), 3),
        ((0, 1, 0), (1, 0, 0), (0, 0, 1), 6),
        ((0, -1, 0), (1, 0, 0), (0, 0, 1), 1),
        ((0, 0, 1), (1, 0, 0), (0, 1, 0), 2),
        ((0, 0, -1), (1, 0, 0), (0, 1, 0), 5),
    )

    def parts(self, p):
        h, r = p["half"], p["pip"]
        parts = [Part("dice", "box", (h, h, h), (0, 0, 0))]
        grid = 0.52 * h
        for normal, u, v, count in self.FACES:
            n, u, v = (np.asarray(a, float) for a in (normal, u, v))
            for k, (a, b) in enumerate(self.LAYOUT[count]):
                pos = n * (h - 0.35) + u * a * grid + v * b * grid
                removable = f"pip_{count}_{k}" if normal == (1, 0, 0) else None
                parts.append(
                    Part(f"pip{count}_{k}", "ellipsoid", (r, r, 0.8), tuple(pos), _q("z", n), "dark", removable, False)
                )
        return parts, h


class Ring(ObjectTemplate):
    name = "Ring"
    params = {"major": (20.0, 25.0), "minor": (5.0, 7.0)}
    looks = {"body": SlotLook(((0.78, 0.66, 0.35), (0.7, 0.71, 0.74), (0.62, 0.4, 0.3)), 0.85, 0.75)}
    texture_style = TextureStyle("gravel", 0.15, 0.08, 8)
    SEGMENTS = 18

    def parts(self, p):
        big, r = p["major"], p["minor"]
        parts = []
        step = 2 * np.pi / self.SEGMENTS
        for i in range(self.SEGMENTS):
            a0, a1 = i * step, (i + 1) * step
            pa = (big * np.cos(a0), 0.0, big * np.sin(a0))
            pb = (big * np.cos(a1), 0.0, big * np.sin(a1))
            parts.append(_capsule_between(f"ring{i}", pa, pb, r))
        x_axis = _q("z", (1, 0, 0))
        parts.append(Part("boss", "cylinder", (r * 0.8, 3.0, 0), (big + r + 1.0, 0, 0), x_axis, "metal", "boss"))
        parts.append(Part("setscrew", "cylinder", (1.6, 1.5, 0), (big + r + 4.2, 0, 0), x_axis, "dark", "boss"))
        return parts, big + r


class Tube(ObjectTemplate):
    name = "Tube"
    params = {"radius": (19.0, 23.0), "half": (26.0, 31.0), "port": (4.0, 5.5)}
    looks = {
        "body": SlotLook(((0.25, 0.55, 0.35), (0.8, 0.8, 0.78), (0.3, 0.35, 0.6)), 0.35, 0.4),
        "accent": SlotLook(((0.15, 0.15, 0.17), (0.85, 0.6, 0.2)), 0.5, 0.6),
    }
    texture_style = TextureStyle("grass", 0.45, 0.1, 5)

    def parts(self, p):
        r, h, port = p["radius"], p["half"], p["port"]
        parts = [
            Part("tube", "cylinder", (r, h, 0), (0, 0, 0)),
            Part("rim_top", "cylinder", (r + 2.0, 2.5, 0), (0, 0, h - 1.5), material="accent"),
            Part("rim_bottom", "cylinder", (r + 2.0, 2.5, 0), (0, 0, -h + 1.5), material="accent"),
            Part("port", "cylinder", (port, 4.0, 0), (r + 3.0, 0, 2.0), _q("z", (1, 0, 0)), "metal", "port"),
            Part("port_cap", "cylinder", (port * 0.6, 1.0, 0), (r + 7.5, 0, 2.0), _q("z", (1, 0, 0)), "dark", "port"),
        ]
        return parts, h + 1.0


class Holder(ObjectTemplate):
    name = "Holder"
    params = {"arm": (16.0, 21.0), "post": (20.0, 24.0), "clamp": (6.0, 8.0)}
    looks = {
        "body": SlotLook(((0.35, 0.38, 0.42), (0.6, 0.3, 0.25), (0.8, 0.78, 0.7)), 0.4, 0.4),
        "accent": SlotLook(((0.85, 0.5, 0.1), (0.2, 0.5, 0.75)), 0.5, 0.5),
    }
    texture_style = TextureStyle("gravel", 0.35, 0.1, 6)

    def parts(self, p):
        arm, post, clamp = p["arm"], p["post"], p["clamp"]
        xa = -10.0 + arm  # arm centre
        xc = -10.0 + 2 * arm  # clamp centre
        parts = [
            Part("base", "box", (26.0, 16.0, 4.0), (2.0, 0, -post - 2.0)),
            Part("post", "cylinder", (5.5, post, 0), (-10.0, 0, 0)),
            Part("arm", "box", (arm, 5.0, 4.0), (xa, 0, post * 0.55)),
            Part("clamp", "cylinder", (clamp, 6.0, 0), (xc, 0, post * 0.55), material="accent", removable="clamp"),
            Part("knob", "sphere", (3.8, 0, 0), (xc, 0, post * 0.55 + 9.0), material="dark", removable="knob"),
            Part("screw", "cylinder", (2.2, 4.5, 0), (xc, -clamp - 3.5, post * 0.55), _q("z", (0, 1, 0)), "metal",
                 "screw"),
        ]
        # the stud holds the post: shift everything so that the post axis is the z axis
        parts = [replace(q, pos=(q.pos[0] + 10.0, q.pos[1], q.pos[2])) for q in parts]
        return parts, post


class Car(ObjectTemplate):
    name = "Car"
    params = {"length": (27.0, 32.0), "wheel": (7.0, 9.0), "cabin": (12.0, 16.0)}
    looks = {
        "body": SlotLook(((0.75, 0.1, 0.1), (0.1, 0.3, 0.7), (0.9, 0.9, 0.88), (0.15, 0.55, 0.3)), 0.7, 0.7),
        "accent": SlotLook(((0.95, 0.9, 0.6),), 0.8, 0.8),
    }
    texture_style = TextureStyle(None, 0.0, 0.06, 4)

    def parts(self, p):
        L, w, cab = p["length"], p["wheel"], p["cabin"]
        parts = [
            Part("chassis", "box", (L, 15.0, 7.0), (0, 0, -4.0)),
            Part("cabin", "box", (cab, 13.0, 6.0), (-3.0, 0, 9.0)),
            Part("windshield", "box", (0.8, 11.0, 4.5), (cab - 2.8, 0, 9.0), material="dark", defectable=False),
        ]
        for sx in (1, -1):
            for sy in (1, -1):
                name = f"wheel_{'f' if sx > 0 else 'r'}{'l' if sy > 0 else 'r'}"
                removable = name if sx > 0 else None
                pos = (sx * (L - 10.0), sy * 15.5, -11.0)
                parts.append(Part(name, "cylinder", (w, 3.0, 0), pos, _q("z", (0, 1, 0)), "dark", removable))
        for sy in (1, -1):
            parts.append(Part(f"headlight_{sy:+d}", "sphere", (2.8, 0, 0), (L, sy * 9.0, -2.0), material="accent",
                              removable=f"headlight_{sy:+d}"))
        parts.append(Part("bumper", "box", (1.5, 14.0, 2.0), (L + 1.0, 0, -8.5), material="metal", removable="bumper"))
        return parts, 15.0


class Bird(ObjectTemplate):
    name = "Bird"
    params = {"body": (23.0, 28.0), "head": (9.5, 12.0), "beak": (6.0, 9.0)}
    looks = {
        "body": SlotLook(((0.25, 0.45, 0.75), (0.8, 0.7, 0.2), (0.55, 0.35, 0.25)), 0.35, 0.4),
        "accent": SlotLook(((0.95, 0.55, 0.1),), 0.5, 0.6),
    }
    texture_style = TextureStyle("grass", 0.3, 0.15, 7)

    def parts(self, p):
        b, h, k = p["body"], p["head"], p["beak"]
        hx = 0.55 * b + 10.0
        parts = [
            Part("torso", "ellipsoid", (b, 16.0, 15.0), (0, 0, -4.0)),
            Part("head", "sphere", (h, 0, 0), (hx, 0, 9.0)),
            Part("beak", "ellipsoid", (k, 2.8, 2.6), (hx + h + k * 0.6, 0, 8.0), material="accent", removable="beak"),
            Part("tail", "box", (10.0, 7.0, 1.5), (-b - 4.0, 0, 0.0), _qrot((0, 1, 0), -20)),
        ]
        for sy in (1, -1):
            parts.append(Part(f"wing_{sy:+d}", "ellipsoid", (17.0, 3.0, 9.0), (-2.0, sy * 15.0, -1.0),
                              _qrot((1, 0, 0), sy * 12)))
            parts.append(Part(f"eye_{sy:+d}", "sphere", (2.0, 0, 0), (hx + h * 0.55, sy * h * 0.62, 12.0),
                              material="dark", removable=f"eye_{sy:+d}", defectable=False))
        return parts, 11.0


class Teapot(ObjectTemplate):
    name = "Teapot"
    params = {"radius": (23.0, 27.0), "height": (18.0, 22.0), "spout": (15.0, 20.0)}
    looks = {
        "body": SlotLook(((0.9, 0.9, 0.88), (0.3, 0.5, 0.45), (0.6, 0.25, 0.2)), 0.75, 0.75),
        "accent": SlotLook(((0.85, 0.7, 0.3),), 0.8, 0.8),
    }
    texture_style = TextureStyle("gravel", 0.12, 0.08, 6)

    def parts(self, p):
        r, h, s = p["radius"], p["height"], p["spout"]
        parts = [
            Part("pot", "ellipsoid", (r, r, h), (0, 0, 0)),
            Part("lid", "cylinder", (11.0, 2.5, 0), (0, 0, h - 0.5), material="accent"),
            Part("knob", "sphere", (4.5, 0, 0), (0, 0, h + 5.0), material="accent", defectable=False),
            Part("foot", "cylinder", (r * 0.7, 2.0, 0), (0, 0, -h + 1.0)),
        ]
        a, m, e = (r * 0.8, 0, -4.0), (r + s * 0.55, 0, 2.0), (r + s, 0, 11.0)
        parts.append(_capsule_between("spout_base", a, m, 4.2, removable="spout"))
        parts.append(_capsule_between("spout_tip", m, e, 3.0, removable="spout"))
        arc = [(-r * 0.8, 0, 10.0), (-r - 10.0, 0, 8.0), (-r - 12.0, 0, -4.0), (-r * 0.85, 0, -10.0)]
        for i in range(3):
            parts.append(_capsule_between(f"handle{i}", arc[i], arc[i + 1], 2.6))
        return parts, h + 9.5


class Doll(ObjectTemplate):
    name = "Doll"
    params = {"torso": (10.0, 12.5), "head": (9.0, 11.0), "arm": (8.0, 10.0)}
    looks = {
        "body": SlotLook(((0.85, 0.3, 0.4), (0.3, 0.6, 0.85), (0.95, 0.85, 0.3)), 0.3, 0.35),
        "accent": SlotLook(((0.96, 0.8, 0.68),), 0.25, 0.3),
    }
    texture_style = TextureStyle("grass", 0.2, 0.1, 6)

    def parts(self, p):
        t, h, a = p["torso"], p["head"], p["arm"]
        parts = [
            Part("torso", "capsule", (t, 8.0, 0), (0, 0, -6.0)),
            Part("head", "sphere", (h, 0, 0), (0, 0, 10.0 + h * 0.7), material="accent"),
            Part("hat", "cylinder", (h * 0.8, 3.0, 0), (0, 0, 10.0 + h * 1.7), material="dark", defectable=False),
            Part("nose", "sphere", (2.0, 0, 0), (h, 0, 10.0 + h * 0.7), material="accent", removable="nose"),
        ]
        for sy in (1, -1):
            parts.append(_capsule_between(f"arm_{sy:+d}", (0, sy * (t + 1), 2.0), (4.0, sy * (t + a), -10.0), 3.4))
            parts.append(Part(f"leg_{sy:+d}", "capsule", (4.4, 7.0, 0), (0, sy * 5.5, -26.0)))
            parts.append(Part(f"eye_{sy:+d}", "sphere", (1.5, 0, 0), (h * 0.85, sy * 3.6, 13.0 + h * 0.7),
                              material="dark", defectable=False))
        for k, z in enumerate((-1.0, -9.0)):
            parts.append(Part(f"button{k}", "sphere", (1.9, 0, 0), (t - 0.4, 0, z), material="dark",
                              removable=f"button{k}", defectable=False))
        return parts, 10.0 + h * 1.7 + 3.0


class Motor(ObjectTemplate):
    name = "Motor"
    params = {"radius": (17.0, 20.0), "half": (21.0, 25.0), "shaft": (6.0, 10.0)}
    looks = {
        "body": SlotLook(((0.62, 0.64, 0.66), (0.2, 0.35, 0.55), (0.55, 0.2, 0.15)), 0.65, 0.6),
        "accent": SlotLook(((0.12, 0.12, 0.13), (0.85, 0.55, 0.1)), 0.4, 0.5),
    }
    texture_style = TextureStyle("gravel", 0.25, 0.08, 8)

    def parts(self, p):
        r, h, s = p["radius"], p["half"], p["shaft"]
        xq = _q("z", (1, 0, 0))
        parts = [
            Part("housing", "cylinder", (r, h, 0), (0, 0, -6.0), xq),
            Part("cap_rear", "cylinder", (r + 1.0, 2.0, 0), (-h - 1.0, 0, -6.0), xq, "dark"),
            Part("cap_front", "cylinder", (r + 1.0, 2.0, 0), (h + 1.0, 0, -6.0), xq, "dark", "cap_front"),
            Part("shaft", "cylinder", (3.0, s, 0), (h + 3.0 + s, 0, -6.0), xq, "metal", "shaft"),
            Part("terminal", "box", (9.0, 8.0, 5.0), (0, 0, r - 6.0 + 4.0), material="accent"),
            Part("feet", "box", (h * 0.8, r + 3.0, 2.0), (0, 0, -6.0 - r - 1.5), material="dark"),
        ]
        for k, ang in enumerate((-50.0, 50.0, -95.0, 95.0)):
            a = np.radians(ang)
            pos = (0.0, np.sin(a) * (r + 1.5), -6.0 + np.cos(a) * (r + 1.5))
            parts.append(Part(f"fin{k}", "box", (h * 0.85, 1.0, 2.5), pos, _qrot((1, 0, 0), -ang), "body"))
        return parts, r - 6.0 + 9.0


CATEGORIES: dict[str, ObjectTemplate] = {
    t.name: t for t in (Bird(), Car(), Cube(), Dice(), Doll(), Holder(), Motor(), Ring(), Teapot(), Tube())
}


def template(name: str) -> ObjectTemplate:
    """The category template called ``name``; the error lists the known categories."""
    if name not in CATEGORIES:
        raise KeyError(f"unknown PiCo-Sim category {name!r}; known categories: {', '.join(CATEGORIES)}")
    return CATEGORIES[name]
