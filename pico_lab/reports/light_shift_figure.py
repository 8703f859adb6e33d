"""``light_shift_maps.png``: fixed defective views under every light, and each method's anomaly map of them.

The figure of the illumination-shift sweep (``conf/experiment/light_shift.yaml``), drawn from the jobs whose folder
still holds ``predictions/`` (one job per method: its lowest seed). The examples are chosen by a rule fixed before
any map is looked at, from the test set alone (the ground-truth masks and the table, never a score), so every method
and every rebuild shows the same views:

    per class (sorted by name), the anomalous image (label 1) under ``example_light`` (I01) with the most
    ground-truth pixels, ties broken by the smaller (object, view); then that object and view under each light.

Rows are the examples; columns the image with its ground-truth outline under each of ``image_lights``, then per
method its map under each of ``map_lights`` (all lights of the split by default), outline in cyan. Each method has
one colour scale for all its panels (from the smallest to the largest value it shows), labelled under its columns.
The PNG is a 256-colour palette image, downscaled until it is at most ``max_bytes``.

Built by :class:`LightShiftFigure`, a Hydra ``on_multirun_end`` callback of the sweep (``hydra.callbacks`` in
``conf/experiment/light_shift.yaml``), which ``task=report run=SWEEP`` rebuilds like the sweep's tables; or by
:func:`write_light_shift_figure`.
"""

from __future__ import annotations

import io
import logging
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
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
    """Method -> the :class:`Predictions` of its lowest-seed job that still holds a complete ``predictions/``,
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
    order = [m for m in method_order if m in found] + sorted(m for m in found if m not in method_order)
    return {m: found[m][1] for m in order}


def _rows(pred: Predictions) -> dict[tuple[str, str, str, str], int]:
    table = pred.table
    keys = zip(*(table[c].astype(str) for c in ("category", "object", "view", "illumination")))
    return {key: int(i) for key, i in zip(keys, table["index"])}


def _row(rows: dict, example: Example, light: str, where: str) -> int:
    key = (example.category, example.object, example.view, light)
    if key not in rows:
        raise FigureError(f"{where}: no test image of {example.category} object {example.object} {example.view} "
                          f"under {light}; the light-shift figure shows every example under every light")
    return rows[key]


def light_shift_figure(
    methods: dict[str, Predictions],
    labels: dict[str, str] | None = None,
    example_light: str = "I01",
    image_lights: Sequence[str] = ("I01", "I04", "I07"),
    map_lights: Sequence[str] | None = None,
    panel_inches: float = 1.0,
):
    """The figure (a matplotlib Figure, layout in the module docstring); None when no method or example."""
    if not methods:
        return None
    labels = {**DEFAULT_LABELS, **(labels or {})}
    first = next(iter(methods.values()))
    split = illumination_split(first) or {}
    role = {light: ROLES[part] for part in ROLES for light in split.get(part, [])}
    lights = list(map_lights) if map_lights else sorted(role) or sorted(first.table["illumination"].unique())
    examples = choose_examples(first, example_light)
    if not examples:
        log.warning("light-shift figure: no anomalous test image under %s; no figure", example_light)
        return None
    names = {m: labels.get(m, m) for m in methods}
    n_rows, n_cols = len(examples), len(image_lights) + len(methods) * len(lights)
    fig = plt.figure(figsize=(panel_inches * n_cols + 0.6, panel_inches * n_rows + 1.3))
    grid = fig.add_gridspec(n_rows + 1, n_cols, height_ratios=[1] * n_rows + [0.07], wspace=0.04, hspace=0.06,
                            left=0.6 / (panel_inches * n_cols + 0.6), right=0.995, top=1 - 0.85 / fig.get_figheight(),
                            bottom=0.45 / fig.get_figheight())
    first_rows = _rows(first)
    for r, example in enumerate(examples):
        for c, light in enumerate(image_lights):
            i = _row(first_rows, example, light, str(first.directory))
            ax = fig.add_subplot(grid[r, c])
            h, w = first.map_shape
            picture = _image(str(first.table.loc[first.table["index"] == i, "path"].iloc[0]), (h, w))
            ax.imshow(picture if picture is not None else np.zeros((h, w, 3), np.uint8))
            ax.contour(first.masks(np.array([i]))[0], levels=[0.5], colors="red", linewidths=0.6)
            _frame(ax, f"image {light}\n({role.get(light, 'test')})" if r == 0 else None)
            if c == 0:
                ax.set_ylabel(f"{example.category}\n{example.object} {example.view}", fontsize=6)
    column = len(image_lights)
    for method, pred in methods.items():
        rows = _rows(pred)
        index = [[_row(rows, e, light, str(pred.directory)) for light in lights] for e in examples]
        shown = np.asarray(pred.maps[np.array(index).reshape(-1)], dtype=np.float32)
        vmin, vmax = float(shown.min()), float(shown.max())
        picture = None
        for r in range(n_rows):
            for j, light in enumerate(lights):
                ax = fig.add_subplot(grid[r, column + j])
                picture = ax.imshow(shown[r * len(lights) + j], cmap="inferno", vmin=vmin, vmax=max(vmax, vmin + 1e-6))
                ax.contour(pred.masks(np.array([index[r][j]]))[0], levels=[0.5], colors="cyan", linewidths=0.5)
                _frame(ax, f"{names[method]} map\n{light} ({role.get(light, 'test')})" if r == 0 else None)
        bar = fig.colorbar(picture, cax=fig.add_subplot(grid[n_rows, column : column + len(lights)]),
                           orientation="horizontal")
        bar.set_label(f"{names[method]}: anomaly map, one scale for its {n_rows * len(lights)} panels", fontsize=6)
        bar.ax.tick_params(labelsize=5)
        column += len(lights)
    train = ", ".join(split.get("train", [])) or "?"
    heldout = ", ".join(split.get("heldout", [])) or "?"
    fig.suptitle(f"Illumination shift: trained under {train}, also tested under the held-out {heldout}\n"
                 f"one fixed defective view per class (largest ground truth under {example_light}); "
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


def write_light_shift_figure(sweep: Path, path: Path | None = None, *, method_group: str = "method",
                             method_order: Sequence[str] = (), max_bytes: int = 300_000, **options: Any
                             ) -> Path | None:
    """Draw the figure of the sweep folder ``sweep`` into ``path`` (default ``sweep/light_shift_maps.png``);
    None, and nothing written, when no job has predictions. ``options`` go to :func:`light_shift_figure`."""
    methods = sweep_predictions(Path(sweep), method_group, method_order)
    fig = light_shift_figure(methods, **options)
    if fig is None:
        log.info("light-shift figure: no job in %s holds predictions with an anomalous image; none drawn", sweep)
        return None
    return save_small_png(fig, Path(path) if path else Path(sweep) / "light_shift_maps.png", max_bytes)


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
    ) -> None:
        if not isinstance(max_bytes, int) or max_bytes < 10_000:
            raise ConfigError(f"LightShiftFigure max_bytes={max_bytes!r}; expected an integer of at least 10000")
        self.name, self.method_group, self.max_bytes = name, method_group, max_bytes
        self.method_order = list(method_order or [])
        self.options = {"labels": dict(labels or {}), "example_light": example_light,
                        "image_lights": list(image_lights or ["I01", "I04", "I07"]),
                        "map_lights": list(map_lights) if map_lights else None}

    def build(self, sweep_dir: Path) -> list[Path]:
        path = write_light_shift_figure(Path(sweep_dir), Path(sweep_dir) / f"{self.name}.png",
                                        method_group=self.method_group, method_order=self.method_order,
                                        max_bytes=self.max_bytes, **self.options)
        return [path] if path else []

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        for path in self.build(Path(config.hydra.sweep.dir)):
            log.info("light-shift figure written to %s", path)
