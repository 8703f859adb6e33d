"""Where an anomaly map puts its mass, by image region and light: ``map_regions.csv`` of a run with an
illumination split.

A pixel-level metric under a held-out light can fall for a reason the metric does not show: a lighting condition
that training never saw (a dark backdrop outside a hard spotlight, a saturated glare spot) can score above the
defects themselves. This report splits every test image's pixels into four disjoint regions and says how large each
is and how high the map scores in it:

- ``defect``: the ground-truth mask;
- ``dark``: outside the mask, luma < ``dark_luma``;
- ``saturated``: outside the mask, luma >= ``saturated_luma``;
- ``other``: the rest.

Luma is the ITU-R BT.601 weighting of the test image as stored, Y = 0.299 R + 0.587 G + 0.114 B rounded to 8 bits
(OpenCV's ``COLOR_BGR2GRAY``), at the map's size (resized with ``INTER_AREA`` where the image is larger).

One row per (class, light, images), ``images`` being ``anomalous`` (image label 1) or ``normal`` (label 0: no
defect region). Columns: ``n_images``; ``share_<region>``, the region's pixels over all pixels of those images;
``map_<region>``, the mean map value over the region's pixels (pooled over the images; empty where the region has
none); for anomalous images ``above_defect``, the share of non-defect pixels scoring above the mean map value of
their own image's defect pixels (pooled over the images; images without defect pixels left out), and
``above_defect_dark``, the share of those pixels that are dark; then the two thresholds used. ``role`` names the
light's part in the split (``train``, ``held out``, or empty).

The images are streamed in chunks of ``chunk`` rows (one chunk's maps, masks and images in memory at a time).
Written at the end of a test pass by :class:`MapRegions` (``callbacks.map_regions``) when the run has an
illumination split, and rebuilt by ``task=report run=DIR`` with the thresholds of the run's
``.hydra/config.yaml`` (the defaults where it has none).
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import lightning as L
import numpy as np
import pandas as pd
from omegaconf import OmegaConf

from pico_lab.errors import ConfigError, did_you_mean
from pico_lab.evaluation.evaluate import illumination_split
from pico_lab.evaluation.evaluator import Evaluator
from pico_lab.evaluation.predictions import Predictions, load_predictions
from pico_lab.reports.figures import FigureError

log = logging.getLogger(__name__)
FILE = "map_regions.csv"
REGIONS = ("defect", "dark", "saturated", "other")
ROLES = {"train": "train", "heldout": "held out"}
COLUMNS = (
    "category", "illumination", "role", "images", "n_images",
    *(f"share_{r}" for r in REGIONS), *(f"map_{r}" for r in REGIONS),
    "above_defect", "above_defect_dark", "dark_luma", "saturated_luma",
)


@dataclass(frozen=True)
class RegionSettings:
    """The thresholds of the regions (8-bit luma) and the streaming chunk (``callbacks.map_regions``)."""

    dark_luma: float = 20.0  # dark: luma below this
    saturated_luma: float = 250.0  # saturated: luma at or above this
    chunk: int = 64  # images read at a time

    @classmethod
    def from_mapping(cls, values: object, where: str) -> RegionSettings:
        """The settings ``values`` holds (missing keys keep their defaults), else one :class:`ConfigError` line
        starting with ``where``."""
        if not isinstance(values, Mapping):
            raise ConfigError(f"{where} is a {type(values).__name__}; expected a mapping")
        names = {f.name for f in dataclasses.fields(cls)}
        for key, value in values.items():
            if key not in names:
                raise ConfigError(f"{where}.{key} is not a map-regions setting{did_you_mean(str(key), names)}; "
                                  f"known: {sorted(names)}")
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                raise ConfigError(f"{where}.{key}={value!r}; expected a number")
        settings = cls(**{k: float(v) if k != "chunk" else v for k, v in values.items()})
        if not 0 <= settings.dark_luma <= settings.saturated_luma <= 256:
            raise ConfigError(f"{where}: dark_luma={settings.dark_luma:g}, saturated_luma={settings.saturated_luma:g}; "
                              "expected 0 <= dark_luma <= saturated_luma <= 256 (8-bit luma)")
        if not isinstance(settings.chunk, int) or settings.chunk < 1:
            raise ConfigError(f"{where}.chunk={settings.chunk!r}; expected a positive integer")
        return settings


def luma(path: str, shape: tuple[int, int]) -> np.ndarray:
    """The 8-bit BT.601 luma of the image at ``path`` at ``shape`` (H, W); an unreadable file is one line."""
    data = cv2.imread(path, cv2.IMREAD_COLOR)
    if data is None:
        raise FigureError(f"cannot read image {path} for {FILE} (moved, or a relative path read from another "
                          "directory?)")
    grey = cv2.cvtColor(data, cv2.COLOR_BGR2GRAY)
    if grey.shape != tuple(shape):
        grey = cv2.resize(grey, shape[::-1], interpolation=cv2.INTER_AREA)
    return grey


def map_regions(pred: Predictions, settings: RegionSettings | None = None) -> pd.DataFrame | None:
    """The ``map_regions.csv`` frame (module docstring); None when the predictions have no illumination split or
    their images are not files (in-memory data)."""
    settings = settings or RegionSettings()
    split = illumination_split(pred)
    if split is None:
        return None
    table = pred.table
    paths = table["path"].astype(str).tolist()
    if any(not p or "://" in p for p in paths):
        log.warning("%s: the test images are not files (in-memory data); no %s", pred.directory, FILE)
        return None
    keys = list(zip(table["category"].astype(str), table["illumination"].astype(str),
                    np.where(table["label"].to_numpy() == 1, "anomalous", "normal").tolist()))
    groups = sorted(set(keys))  # "anomalous" sorts before "normal"
    number = {key: i for i, key in enumerate(groups)}
    group_of = np.array([number[k] for k in keys], dtype=np.int64)
    n = len(groups)
    images = np.zeros(n)
    pixels, counts, sums = np.zeros(n), np.zeros((n, len(REGIONS))), np.zeros((n, len(REGIONS)))
    nondefect, above, above_dark = np.zeros(n), np.zeros(n), np.zeros(n)
    shape = pred.map_shape
    rows = table["index"].to_numpy()
    for start in range(0, len(rows), settings.chunk):
        part = rows[start : start + settings.chunk]
        maps = np.asarray(pred.maps[part], dtype=np.float32)
        defect = pred.masks(part)
        grey = np.stack([luma(paths[i], shape) for i in range(start, start + len(part))])
        dark = ~defect & (grey < settings.dark_luma)
        saturated = ~defect & ~dark & (grey >= settings.saturated_luma)
        other = ~(defect | dark | saturated)
        regions = (defect, dark, saturated, other)
        g = group_of[start : start + len(part)]
        np.add.at(images, g, 1)
        np.add.at(pixels, g, maps[0].size)
        for r, region in enumerate(regions):
            np.add.at(counts[:, r], g, region.sum(axis=(1, 2)))
            np.add.at(sums[:, r], g, np.where(region, maps, 0).sum(axis=(1, 2), dtype=np.float64))
        size = defect.sum(axis=(1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            level = np.where(defect, maps, 0).sum(axis=(1, 2), dtype=np.float64) / size
        has = size > 0  # images without defect pixels have no defect level to compare with
        high = ~defect & (maps > level[:, None, None].astype(np.float32))
        np.add.at(nondefect, g[has], (~defect[has]).sum(axis=(1, 2)))
        np.add.at(above, g[has], high[has].sum(axis=(1, 2)))
        np.add.at(above_dark, g[has], (high & dark)[has].sum(axis=(1, 2)))
        del maps, defect, grey, dark, saturated, other, regions, high
    role = {light: ROLES[part] for part in ROLES for light in split[part]}
    out = []
    for i, (category, light, kind) in enumerate(groups):
        row = {"category": category, "illumination": light, "role": role.get(light, ""), "images": kind,
               "n_images": int(images[i])}
        row.update({f"share_{r}": counts[i, j] / pixels[i] for j, r in enumerate(REGIONS)})
        row.update({f"map_{r}": sums[i, j] / counts[i, j] if counts[i, j] else None for j, r in enumerate(REGIONS)})
        row["above_defect"] = above[i] / nondefect[i] if nondefect[i] else None
        row["above_defect_dark"] = above_dark[i] / above[i] if above[i] else None
        row.update(dark_luma=settings.dark_luma, saturated_luma=settings.saturated_luma)
        out.append(row)
    return pd.DataFrame(out, columns=list(COLUMNS))


def save_map_regions(frame: pd.DataFrame, directory: Path) -> Path:
    """Write ``frame`` as ``directory/map_regions.csv`` (six significant digits); returns the path."""
    path = Path(directory) / FILE
    frame.to_csv(path, index=False, float_format="%.6g")
    return path


def write_map_regions(pred: Predictions, directory: Path, settings: RegionSettings | None = None) -> Path | None:
    """``directory/map_regions.csv`` (module docstring); None, and nothing written, where there is none."""
    frame = map_regions(pred, settings)
    return None if frame is None else save_map_regions(frame, directory)


def run_settings(run: Path) -> RegionSettings:
    """The thresholds of ``run``'s ``.hydra/config.yaml`` (``callbacks.map_regions``), else the defaults."""
    config = Path(run) / ".hydra" / "config.yaml"
    node = OmegaConf.select(OmegaConf.load(config), "callbacks.map_regions") if config.is_file() else None
    if node is None:
        return RegionSettings()
    values = {k: v for k, v in OmegaConf.to_container(node, resolve=False).items() if k != "_target_"}
    return RegionSettings.from_mapping(values, f"{config}: callbacks.map_regions")


class MapRegions(L.Callback):
    """Write ``map_regions.csv`` beside each evaluator's ``metrics.json`` at the end of a test pass (rank 0), for a
    run with an illumination split; the keywords are :class:`RegionSettings` fields."""

    def __init__(self, **settings: object) -> None:
        self.settings = RegionSettings.from_mapping(settings, "callbacks.map_regions")

    def on_test_end(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        # on_test_end comes after every callback's on_test_epoch_end, where the evaluator writes the predictions
        if not trainer.is_global_zero:
            return
        for callback in trainer.callbacks:
            if isinstance(callback, Evaluator) and (callback.predictions_dir / "meta.json").is_file():
                path = write_map_regions(load_predictions(callback.predictions_dir), callback.output_dir,
                                         self.settings)
                if path is not None:
                    log.info("map regions written to %s", path)
