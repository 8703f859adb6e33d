"""``light_shift_maps.png``: fixed defective views under every light, and each method's anomaly map of them.

The figure of the illumination-shift sweep (``conf/experiment/light_shift.yaml``), drawn from the jobs whose folder
still holds ``predictions/`` (per method: its lowest seed) and from the panels they left in ``light_shift_maps.npz``
beside the PNG. That file holds what the figure shows and nothing more (per method: its seed, each panel's map and
ground truth at ``panel_pixels``, the maps as 8-bit steps of that method's colour scale; the image panels), so the
figure can be rebuilt from committed files after the 575-MB ``predictions/`` of a job are deleted; a method whose
predictions of a lower seed appear later is redrawn from them. The examples are chosen by a rule fixed before any
map is looked at, from the test set alone (the ground-truth masks and the table, never a score), so every method
and every rebuild shows the same views:

    per class (sorted by name), the anomalous image (label 1) under ``example_light`` (I01) with the most
    ground-truth pixels, ties broken by the smaller (object, view); then that object and view under each light.

Rows are the examples; columns the image with its ground-truth outline under each of ``image_lights``, then per
method its map under each of ``map_lights`` (all lights of the split by default), outline in cyan. Each method has
one colour scale for all its panels (from the smallest to the largest value it shows), labelled under its columns
with the seed shown. The PNG is a 256-colour palette image, downscaled until it is at most ``max_bytes``.

Built by :class:`LightShiftFigure`, a Hydra ``on_multirun_end`` callback of the sweep (``hydra.callbacks`` in
``conf/experiment/light_shift.yaml``), which ``task=report run=SWEEP`` rebuilds like the sweep's tables; or by
:func:`write_light_shift_figure`.
"""

from __future__ import annotations

import io
import json
import logging
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import cv2  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from hydra.experimental.callback import Callback  # noqa: E402
from omegaconf import DictConfig  # noqa: E402
from PIL import Image  # noqa: E402

from pico_lab.errors import ConfigError  # noqa: E402
from pico_lab.evaluation.evaluate import illumination_split  # noqa: E402
from pico_lab.evaluation.predictions import Predictions, PredictionsError, load_predictions  # noqa: E402
from pico_lab.reports.comparison_table import DEFAULT_LABELS  # noqa: E402
from pico_lab.reports.figures import FigureError, _image  # noqa: E402
from pico_lab.reports.sweep import read_sweep  # noqa: E402

log = logging.getLogger(__name__)
ROLES = {"train": "train", "heldout": "held out"}


@dataclass(frozen=True)
class Example:
    """One fixed defective view: class, object and view (shown under every light)."""

    category: str
    object: str
    view: str


def choose_examples(pred: Predictions, light: str = "I01") -> list[Example]:
    """Per class, the anomalous image under ``light`` with the most ground-truth pixels (ties: the smaller
    (object, view)); a class without one is left out."""
    table = pred.table
    chosen = []
    for category in sorted(table["category"].astype(str).unique()):
        rows = table.index[(table["category"] == category) & (table["illumination"] == light)
                           & (table["label"] == 1)].to_numpy()
        if not len(rows):
            continue
        area = pred.masks(table.loc[rows, "index"].to_numpy()).sum(axis=(1, 2))
        key = [(-int(a), str(table.loc[r, "object"]), str(table.loc[r, "view"])) for a, r in zip(area, rows)]
        _, obj, view = min(key)
        chosen.append(Example(category, obj, view))
    return chosen


def sweep_predictions(sweep: Path, method_group: str = "method", method_order: Sequence[str] = ()) -> dict:
    """Method -> (seed, :class:`Predictions`) of its lowest-seed job that still holds a complete ``predictions/``,
    in ``method_order`` (the others after it, by name)."""
    found: dict[str, tuple[Any, Predictions]] = {}
    for record in read_sweep(sweep):
        if not (record.directory / "predictions").is_dir():
            continue
        try:
            pred = load_predictions(record.directory / "predictions")
        except PredictionsError as err:  # a job still writing, or one whose maps were deleted: not shown
            log.warning("light-shift figure: %s left out (%s)", record.directory.name, err)
            continue
        method, seed = record.choice(method_group), record.value("seed", 0)
        if method not in found or seed < found[method][0]:
            found[method] = (seed, pred)
    return {m: found[m] for m in _ordered(found, method_order)}


def _ordered(methods, method_order: Sequence[str]) -> list[str]:
    return [m for m in method_order if m in methods] + sorted(m for m in methods if m not in method_order)


@dataclass(frozen=True)
class Layout:
    """What the panels show: a cache of another layout is not used."""

    examples: tuple[Example, ...]
    example_light: str
    image_lights: tuple[str, ...]
    map_lights: tuple[str, ...]
    split: dict[str, list[str]]
    panel_pixels: int


@dataclass(frozen=True)
class Panels:
    """One method's columns: the job and seed they come from, its maps as 8-bit steps of its colour scale
    ``[low, high]`` and the ground truth as 8-bit area shares, both (examples, lights, pixels, pixels) uint8."""

    job: str
    seed: int
    low: float
    high: float
    steps: np.ndarray
    truth: np.ndarray

    def maps(self) -> np.ndarray:
        return self.low + self.steps.astype(np.float32) * np.float32((self.high - self.low) / 255)


def _rows(pred: Predictions) -> dict[tuple[str, str, str, str], int]:
    table = pred.table
    keys = zip(*(table[c].astype(str) for c in ("category", "object", "view", "illumination")))
    return {key: int(i) for key, i in zip(keys, table["index"])}


def _indices(pred: Predictions, layout: Layout, lights: Sequence[str]) -> np.ndarray:
    """Row index of every (example, light), shape (examples, lights)."""
    rows = _rows(pred)
    missing = [(e, light) for e in layout.examples for light in lights
               if (e.category, e.object, e.view, light) not in rows]
    if missing:
        (e, light), where = missing[0], pred.directory
        raise FigureError(f"{where}: no test image of {e.category} object {e.object} {e.view} under {light}; the "
                          "light-shift figure shows every example under every light")
    return np.array([[rows[(e.category, e.object, e.view, light)] for light in lights] for e in layout.examples])


def _shrink(stack: np.ndarray, pixels: int) -> np.ndarray:
    """(..., h, w[, 3]) -> (..., pixels, pixels[, 3]), area-averaged (float32)."""
    lead = stack.shape[:2]
    flat = stack.reshape(-1, *stack.shape[2:]).astype(np.float32)
    small = [cv2.resize(a, (pixels, pixels), interpolation=cv2.INTER_AREA) for a in flat]
    return np.stack(small).reshape(*lead, *small[0].shape)


def _steps(values: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(values), 0, 255).astype(np.uint8)


def method_panels(pred: Predictions, layout: Layout, job: str, seed: int) -> Panels:
    """The panels of one method's predictions."""
    index = _indices(pred, layout, layout.map_lights)
    maps = _shrink(np.asarray(pred.maps[index.reshape(-1)], np.float32).reshape(*index.shape, *pred.map_shape),
                   layout.panel_pixels)
    low, high = float(maps.min()), float(maps.max())
    high = max(high, low + 1e-6)
    truth = _shrink(pred.masks(index.reshape(-1)).reshape(*index.shape, *pred.map_shape), layout.panel_pixels)
    return Panels(job, int(seed), low, high, _steps((maps - low) * (255 / (high - low))), _steps(truth * 255))


def image_panels(pred: Predictions, layout: Layout) -> tuple[np.ndarray, np.ndarray]:
    """The test images of the examples under ``image_lights`` (examples, lights, pixels, pixels, 3) and their
    ground truth as 8-bit area shares, read from the files the predictions name."""
    index = _indices(pred, layout, layout.image_lights)
    paths = pred.table.set_index("index")["path"].astype(str)
    size = pred.map_shape
    read = [_image(paths[i], size) for i in index.reshape(-1)]  # None: in-memory data, shown blank
    images = np.stack([np.zeros((*size, 3), np.uint8) if r is None else r for r in read])
    images = images.reshape(*index.shape, *size, 3)
    truth = pred.masks(index.reshape(-1)).reshape(*index.shape, *size)
    pixels = layout.panel_pixels
    return _steps(_shrink(images, pixels)), _steps(_shrink(truth, pixels) * 255)


def save_panels(path: Path, layout: Layout, images: np.ndarray, image_truth: np.ndarray,
                panels: dict[str, Panels]) -> Path:
    """Write the figure's panels to ``path`` (``.npz``, compressed, no pickles)."""
    head = {"layout": {**asdict(layout), "examples": [asdict(e) for e in layout.examples]},
            "methods": {m: {"job": p.job, "seed": p.seed, "low": p.low, "high": p.high} for m, p in panels.items()}}
    arrays = {"head": np.array(json.dumps(head)), "images": images, "image_truth": image_truth}
    for number, p in enumerate(panels.values()):
        arrays[f"steps_{number}"], arrays[f"truth_{number}"] = p.steps, p.truth
    with open(path, "wb") as handle:
        np.savez_compressed(handle, **arrays)
    return Path(path)


def load_panels(path: Path) -> tuple[Layout, np.ndarray, np.ndarray, dict[str, Panels]]:
    """What :func:`save_panels` wrote; a damaged or foreign file is one line naming it."""
    try:
        with np.load(path, allow_pickle=False) as data:
            head = json.loads(str(data["head"]))
            raw = dict(head["layout"])
            raw["examples"] = tuple(Example(**e) for e in raw["examples"])
            raw["image_lights"], raw["map_lights"] = tuple(raw["image_lights"]), tuple(raw["map_lights"])
            layout = Layout(**raw)
            panels = {m: Panels(str(v["job"]), int(v["seed"]), float(v["low"]), float(v["high"]),
                                data[f"steps_{n}"], data[f"truth_{n}"])
                      for n, (m, v) in enumerate(head["methods"].items())}
            images, image_truth = data["images"], data["image_truth"]
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise FigureError(f"{path}: not the light-shift figure's panels ({type(err).__name__}: {err}); delete it "
                          "to redraw from the jobs' predictions") from None
    shape = (len(layout.examples), len(layout.map_lights), layout.panel_pixels, layout.panel_pixels)
    bad = [m for m, p in panels.items() if p.steps.shape != shape or p.truth.shape != shape]
    if bad or images.shape[:2] != (len(layout.examples), len(layout.image_lights)):
        raise FigureError(f"{path}: panels of {bad or 'the images'} do not match its layout; delete it to redraw "
                          "from the jobs' predictions")
    return layout, images, image_truth, panels


def light_shift_figure(layout: Layout, images: np.ndarray, image_truth: np.ndarray, panels: dict[str, Panels],
                       labels: dict[str, str] | None = None, panel_inches: float = 1.0):
    """The figure (a matplotlib Figure, layout in the module docstring) of the panels."""
    labels = {**DEFAULT_LABELS, **(labels or {})}
    role = {light: ROLES[part] for part in ROLES for light in layout.split.get(part, [])}
    lights = layout.map_lights
    n_rows, n_cols = len(layout.examples), len(layout.image_lights) + len(panels) * len(lights)
    fig = plt.figure(figsize=(panel_inches * n_cols + 0.6, panel_inches * n_rows + 1.3))
    grid = fig.add_gridspec(n_rows + 1, n_cols, height_ratios=[1] * n_rows + [0.07], wspace=0.04, hspace=0.06,
                            left=0.6 / (panel_inches * n_cols + 0.6), right=0.995, top=1 - 0.85 / fig.get_figheight(),
                            bottom=0.45 / fig.get_figheight())
    for r, example in enumerate(layout.examples):
        for c, light in enumerate(layout.image_lights):
            ax = fig.add_subplot(grid[r, c])
            ax.imshow(images[r, c])
            ax.contour(image_truth[r, c], levels=[127.5], colors="red", linewidths=0.6)
            _frame(ax, f"image {light}\n({role.get(light, 'test')})" if r == 0 else None)
            if c == 0:
                ax.set_ylabel(f"{example.category}\n{example.object} {example.view}", fontsize=6)
    column = len(layout.image_lights)
    for method, p in panels.items():
        name, maps, picture = labels.get(method, method), p.maps(), None
        for r in range(n_rows):
            for j, light in enumerate(lights):
                ax = fig.add_subplot(grid[r, column + j])
                picture = ax.imshow(maps[r, j], cmap="inferno", vmin=p.low, vmax=p.high)
                ax.contour(p.truth[r, j], levels=[127.5], colors="cyan", linewidths=0.5)
                _frame(ax, f"{name} map\n{light} ({role.get(light, 'test')})" if r == 0 else None)
        bar = fig.colorbar(picture, cax=fig.add_subplot(grid[n_rows, column : column + len(lights)]),
                           orientation="horizontal")
        bar.set_label(f"{name}, seed {p.seed}: anomaly map, one scale for its {n_rows * len(lights)} panels",
                      fontsize=6)
        bar.ax.tick_params(labelsize=5)
        column += len(lights)
    train = ", ".join(layout.split.get("train", [])) or "?"
    heldout = ", ".join(layout.split.get("heldout", [])) or "?"
    fig.suptitle(f"Illumination shift: trained under {train}, also tested under the held-out {heldout}\n"
                 f"one fixed defective view per class (largest ground truth under {layout.example_light}); "
                 "outline: ground truth", fontsize=7)
    return fig


def _frame(ax, title: str | None) -> None:
    ax.set_xticks([])
    ax.set_yticks([])
    if title:
        ax.set_title(title, fontsize=5.5)


def save_small_png(fig, path: Path, max_bytes: int = 300_000, dpi: int = 110) -> Path:
    """Save ``fig`` as a 256-colour palette PNG of at most ``max_bytes``, downscaling until it fits."""
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=dpi)
    plt.close(fig)
    image = Image.open(io.BytesIO(buffer.getvalue())).convert("RGB")
    scale = 1.0
    for _ in range(12):
        size = (max(1, round(image.width * scale)), max(1, round(image.height * scale)))
        shown = image if scale == 1.0 else image.resize(size, Image.Resampling.LANCZOS)
        out = io.BytesIO()
        shown.quantize(colors=256, method=Image.Quantize.MEDIANCUT).save(out, format="PNG", optimize=True)
        if out.tell() <= max_bytes:
            Path(path).write_bytes(out.getvalue())
            return Path(path)
        scale *= 0.95 * (max_bytes / out.tell()) ** 0.5
    raise FigureError(f"{path}: cannot fit the figure into {max_bytes} bytes")


def _same(panels: dict[str, Panels], other: dict[str, Panels]) -> bool:
    """Whether two sets of panels show the same methods, jobs and pixels, in the same order."""
    if list(panels) != list(other):
        return False
    return all((p.job, p.seed, p.low, p.high) == (q.job, q.seed, q.low, q.high) and np.array_equal(p.steps, q.steps)
               and np.array_equal(p.truth, q.truth) for p, q in ((panels[m], other[m]) for m in panels))


def _layout(pred: Predictions, example_light: str, image_lights: Sequence[str], map_lights: Sequence[str] | None,
            panel_pixels: int) -> Layout | None:
    split = illumination_split(pred) or {}
    role = [light for part in ROLES for light in split.get(part, [])]
    lights = list(map_lights) if map_lights else sorted(role) or sorted(pred.table["illumination"].unique())
    examples = choose_examples(pred, example_light)
    if not examples:
        return None
    return Layout(tuple(examples), example_light, tuple(image_lights), tuple(lights), dict(split), panel_pixels)


def write_light_shift_figure(sweep: Path, path: Path | None = None, *, method_group: str = "method",
                             method_order: Sequence[str] = (), max_bytes: int = 300_000,
                             labels: dict[str, str] | None = None, example_light: str = "I01",
                             image_lights: Sequence[str] = ("I01", "I04", "I07"),
                             map_lights: Sequence[str] | None = None, panel_pixels: int = 64) -> Path | None:
    """Draw the figure of the sweep folder ``sweep`` into ``path`` (default ``sweep/light_shift_maps.png``) from
    the jobs' predictions and the panels beside it (``.npz``, rewritten); None, and nothing written, when neither
    has a method to show."""
    path = Path(path) if path else Path(sweep) / "light_shift_maps.png"
    store = path.with_suffix(".npz")
    fresh = sweep_predictions(Path(sweep), method_group, method_order)
    layout = None
    if fresh:
        layout = _layout(next(iter(fresh.values()))[1], example_light, image_lights, map_lights, panel_pixels)
    cached: dict[str, Panels] = {}
    images = image_truth = None
    if store.is_file():
        stored, stored_images, stored_truth, stored_panels = load_panels(store)
        wanted = (example_light, tuple(image_lights), panel_pixels)
        if (stored.example_light, stored.image_lights, stored.panel_pixels) != wanted or \
                (map_lights and stored.map_lights != tuple(map_lights)) or (layout and stored != layout):
            log.warning("light-shift figure: %s shows another layout; not used", store)
        else:
            layout, images, image_truth, cached = stored, stored_images, stored_truth, stored_panels
    if layout is None:
        log.info("light-shift figure: no job in %s holds predictions with an anomalous image; none drawn", sweep)
        return None
    panels = dict(cached)
    for method, (seed, pred) in fresh.items():
        if method not in cached or seed <= cached[method].seed:
            panels[method] = method_panels(pred, layout, pred.directory.parent.name, seed)
    if images is None:
        images, image_truth = image_panels(next(iter(fresh.values()))[1], layout)
    panels = {m: panels[m] for m in _ordered(panels, method_order)}
    if not (cached and _same(panels, cached)):  # a rebuild that finds the same panels leaves the file alone
        save_panels(store, layout, images, image_truth, panels)
    fig = light_shift_figure(layout, images, image_truth, panels, labels)
    return save_small_png(fig, path, max_bytes)


class LightShiftFigure(Callback):
    """Writes ``<name>.png`` into the sweep folder at the end of the grid (module docstring)."""

    def __init__(
        self,
        name: str = "light_shift_maps",
        method_group: str = "method",
        method_order: list[str] | None = None,
        labels: dict[str, str] | None = None,
        example_light: str = "I01",
        image_lights: list[str] | None = None,
        map_lights: list[str] | None = None,
        max_bytes: int = 300_000,
        panel_pixels: int = 64,
    ) -> None:
        if not isinstance(max_bytes, int) or max_bytes < 10_000:
            raise ConfigError(f"LightShiftFigure max_bytes={max_bytes!r}; expected an integer of at least 10000")
        if not isinstance(panel_pixels, int) or not 8 <= panel_pixels <= 256:
            raise ConfigError(f"LightShiftFigure panel_pixels={panel_pixels!r}; expected an integer in [8, 256]")
        self.name, self.method_group, self.max_bytes = name, method_group, max_bytes
        self.method_order = list(method_order or [])
        self.options = {"labels": dict(labels or {}), "example_light": example_light,
                        "image_lights": list(image_lights or ["I01", "I04", "I07"]),
                        "map_lights": list(map_lights) if map_lights else None, "panel_pixels": panel_pixels}

    def build(self, sweep_dir: Path) -> list[Path]:
        path = write_light_shift_figure(Path(sweep_dir), Path(sweep_dir) / f"{self.name}.png",
                                        method_group=self.method_group, method_order=self.method_order,
                                        max_bytes=self.max_bytes, **self.options)
        return [path] if path else []

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        for path in self.build(Path(config.hydra.sweep.dir)):
            log.info("light-shift figure written to %s", path)
