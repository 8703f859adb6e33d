"""The per-image predictions file set every test run writes (framework-independent, format v2).

Directory ``<run dir>/predictions/``:

- ``predictions.csv`` — one row per test image, in test order (rank by rank after a multi-process
  run, duplicates of the distributed sampler's padding removed): ``index`` (row of the arrays below),
  ``path``, ``mask_path`` (empty when the image has no mask file), ``category``, ``object``,
  ``view``, ``illumination``, ``label`` (image anomaly, 0/1), ``object_label`` (0/1),
  ``pred_score`` (raw image score), ``uncertainty``.
- ``maps.npy`` — (N, H, W) float16 anomaly maps (row ``index``), at the evaluation size (256×256
  on M2AD), exactly as scored (after any smoothing).
- ``masks.npy`` — (N, ceil(H·W/8)) uint8, the binary ground-truth masks bit-packed row-major:
  ``np.unpackbits(m, axis=1, count=H*W).reshape(N, H, W)``.
- ``meta.json`` — ``format``, ``version``, ``num_images``, ``map_shape``, ``map_dtype``,
  ``mask_encoding``, ``image_threshold`` (validation threshold or null), evaluator settings and, where the
  data set records them, ``defect_types``: ``[[category, object, type], ...]`` of its NG objects.

Both ``.npy`` files open with ``np.load(path, mmap_mode="r")``; the CSV with any CSV reader (read
string columns as strings: object names such as ``007`` are not numbers).
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pandas as pd
import torch

from pico_lab.data.errors import DataError
from pico_lab.errors import StorageError
from pico_lab.evaluation.npy_stream import NpyStreamWriter
from pico_lab.metrics.arrays import PredictionArrays
from pico_lab.metrics.errors import MetricInputError
from pico_lab.metrics.keys import stable_keys

FORMAT, VERSION = "pico-lab-predictions", 2
READABLE_VERSIONS = (1, 2)
STRING_COLUMNS = ("path", "mask_path", "category", "object", "view", "illumination")
INT_COLUMNS = ("label", "object_label")
FLOAT_COLUMNS = ("pred_score", "uncertainty")
COLUMNS = ("index", *STRING_COLUMNS, *INT_COLUMNS, *FLOAT_COLUMNS)
TABLE, MAPS, MASKS, META = "predictions.csv", "maps.npy", "masks.npy", "meta.json"
MAP_DTYPES = ("float16", "float32")


class PredictionsError(DataError, MetricInputError):
    """A predictions directory that is damaged or was edited by hand: one line naming the file and the problem."""


class IncompletePredictions(PredictionsError, FileNotFoundError):
    """A file of the predictions set is missing."""


def _numpy(value, name: str) -> np.ndarray:
    if isinstance(value, torch.Tensor):
        return value.detach().cpu().float().numpy() if value.is_floating_point() else value.detach().cpu().numpy()
    return np.asarray(value)


def _maps(value, name: str) -> np.ndarray:
    array = _numpy(value, name)
    if array.ndim == 4 and array.shape[1] == 1:
        array = array[:, 0]
    if array.ndim != 3:
        raise MetricInputError(f"{name} must be (B, 1, H, W) or (B, H, W), got shape {array.shape}")
    return array


class PredictionWriter:
    """Append test outputs batch by batch; ``close()`` writes the table and fixes the arrays."""

    def __init__(self, directory: str | Path, map_dtype: str = "float16") -> None:
        if map_dtype not in MAP_DTYPES:
            raise MetricInputError(f"map_dtype must be one of {MAP_DTYPES}, got {map_dtype!r}")
        self.directory = Path(directory)
        self.map_dtype = map_dtype
        self.records: dict[str, list] = {c: [] for c in COLUMNS[1:]}
        self.map_shape: tuple[int, int] | None = None
        self._maps: NpyStreamWriter | None = None
        self._masks: NpyStreamWriter | None = None

    def __len__(self) -> int:
        return len(self.records["pred_score"])

    def append(self, outputs: Mapping) -> None:
        """Validate and store one batch of outputs (``anomaly_map``, ``mask``, ``pred_score``, ...)."""
        missing = [k for k in ("anomaly_map", "mask", "pred_score", "label", "object_label") if k not in outputs]
        if missing:
            raise MetricInputError(f"test outputs lack {missing}; they have {sorted(outputs)}")
        scores = _numpy(outputs["pred_score"], "pred_score").astype(np.float64).reshape(-1)
        size = scores.size
        strings = {c: [str(s) for s in outputs.get(c, [""] * size)] for c in STRING_COLUMNS}
        maps, masks = _maps(outputs["anomaly_map"], "anomaly_map"), _maps(outputs["mask"], "mask")
        where = f"batch starting at image {strings['path'][0]!r}" if size else "empty batch"
        if maps.shape != masks.shape:
            raise MetricInputError(
                f"{where}: anomaly_map is {maps.shape[1:]} but mask is {masks.shape[1:]} (per image); the evaluator "
                "compares maps at the mask's size — the model's scorer must return maps at the mask size"
            )
        if len(maps) != size or any(len(v) != size for v in strings.values()):
            raise MetricInputError(f"{where}: fields differ in batch size ({size} scores, {len(maps)} maps)")
        for name, values in (("pred_score", scores), ("anomaly_map", maps)):
            finite = np.isfinite(values.reshape(size, -1)).all(axis=1) if size else np.ones(0, bool)
            if not finite.all():
                bad = strings["path"][int(np.flatnonzero(~finite)[0])]
                raise MetricInputError(f"{name} is NaN/inf for {int((~finite).sum())} image(s), first {bad!r}")
        stored = maps.astype(self.map_dtype)
        if not np.isfinite(stored).all():
            raise MetricInputError(
                f"{where}: anomaly_map values up to {float(np.abs(maps).max()):.4g} overflow {self.map_dtype}; "
                "set the evaluator's map_dtype to float32"
            )
        if self.map_shape is None:
            self.map_shape = tuple(maps.shape[1:])
            pixels = self.map_shape[0] * self.map_shape[1]
            with self._writing(self.directory / MAPS):
                self._maps = NpyStreamWriter(self.directory / MAPS, self.map_dtype, self.map_shape)
            with self._writing(self.directory / MASKS):
                self._masks = NpyStreamWriter(self.directory / MASKS, np.uint8, ((pixels + 7) // 8,))
        elif tuple(maps.shape[1:]) != self.map_shape:
            raise MetricInputError(f"{where}: map size changed from {self.map_shape} to {maps.shape[1:]}")
        with self._writing(self._maps.path):
            self._maps.append(stored)
        with self._writing(self._masks.path):
            self._masks.append(np.packbits(masks.reshape(size, -1) > 0.5, axis=1))
        labels = {c: _numpy(outputs[c], c).reshape(-1).astype(np.int64) for c in INT_COLUMNS}
        uncertainty = _numpy(outputs.get("uncertainty", np.full(size, np.nan)), "uncertainty").reshape(-1)
        for c in STRING_COLUMNS:
            self.records[c] += strings[c]
        for c in INT_COLUMNS:
            self.records[c] += labels[c].tolist()
        self.records["pred_score"] += scores.tolist()
        self.records["uncertainty"] += uncertainty.astype(np.float64).tolist()

    def discard(self) -> None:
        """Close and delete what a failed run wrote: a ``maps.npy`` whose header counts the rows written so far
        reads as a complete (smaller) result. The directory goes too when nothing else is in it."""
        for stream in (self._maps, self._masks):
            if stream is not None:
                stream.discard()
        for name in (MAPS, MASKS, TABLE, META):
            (self.directory / name).unlink(missing_ok=True)
        if self.directory.is_dir() and not any(self.directory.iterdir()):
            self.directory.rmdir()

    @contextmanager
    def _writing(self, path: Path) -> Iterator[None]:
        """A failed write of ``path`` (disk full, quota, I/O error): the partial files go, one StorageError line."""
        try:
            yield
        except OSError as err:
            self.discard()
            raise StorageError.of(path, err) from err

    def close(self, meta: Mapping | None = None) -> Path:
        """Write ``predictions.csv`` and ``meta.json``; returns the directory."""
        self.directory.mkdir(parents=True, exist_ok=True)
        if self._maps is None:
            raise MetricInputError("no test predictions were recorded (empty test set?)")
        with self._writing(self._maps.path):
            self._maps.close()
        with self._writing(self._masks.path):
            self._masks.close()
        table = pd.DataFrame(self.records)
        root = (meta or {}).get("data_root")
        if root:
            for column in ("path", "mask_path"):
                table[column] = [relative_to_root(v, root) for v in table[column]]
        table.insert(0, "index", np.arange(len(table)))
        with self._writing(self.directory / TABLE):
            table.to_csv(self.directory / TABLE, index=False)
        info = {
            "format": FORMAT,
            "version": VERSION,
            "num_images": len(table),
            "map_shape": list(self.map_shape),
            "map_dtype": self.map_dtype,
            "mask_encoding": "numpy.packbits(axis=1) of the row-major (H, W) mask",
            **dict(meta or {}),
        }
        with self._writing(self.directory / META):
            (self.directory / META).write_text(json.dumps(info, indent=2))
        return self.directory


@dataclass
class Predictions:
    """A loaded predictions directory: the table plus maps and packed masks read from their files.

    ``maps`` and ``packed_masks`` open a fresh memory map on each access, so whatever an evaluation
    reads (one class's rows at a time) is mapped only while it is copied out: the pages of a map that
    stays open count in the process's resident memory (4,320 maps of 256² in float16 are 0.57 GB).
    """

    directory: Path
    table: pd.DataFrame
    meta: dict

    @property
    def maps(self) -> np.ndarray:
        return np.load(self.directory / MAPS, mmap_mode="r")

    @property
    def packed_masks(self) -> np.ndarray:
        return np.load(self.directory / MASKS, mmap_mode="r")

    @property
    def map_shape(self) -> tuple[int, int]:
        return tuple(self.maps.shape[1:])

    def describe(self, row: int) -> str:
        """Which image row ``row`` is: its path, class, object, view and illumination."""
        r = self.table.iloc[int(row)]
        return f"row {int(row)} ({r['path']}: {r['category']} object {r['object']} {r['view']} {r['illumination']})"

    def check_finite(self, chunk: int = 256) -> None:
        """Refuse NaN/inf scores or maps (a damaged or edited file), naming the first such image: the metrics
        would name only a position in the arrays they are given."""
        scores = self.table["pred_score"].to_numpy(np.float64)
        bad = np.flatnonzero(~np.isfinite(scores))
        if bad.size:
            raise PredictionsError(f"{self.directory / TABLE}: pred_score is {scores[bad[0]]} for {bad.size} "
                                   f"image(s), first {self.describe(bad[0])}")
        maps = self.maps
        for start in range(0, len(maps), chunk):
            block = np.asarray(maps[start : start + chunk])
            finite = np.isfinite(block.reshape(len(block), -1)).all(axis=1)
            if not finite.all():
                first = start + int(np.flatnonzero(~finite)[0])
                raise PredictionsError(f"{self.directory / MAPS}: the anomaly map of {self.describe(first)} "
                                       "holds NaN/inf (the first such image)")

    def masks(self, rows: np.ndarray) -> np.ndarray:
        """Unpacked boolean masks (len(rows), H, W) of the given rows."""
        h, w = self.map_shape
        return np.unpackbits(self.packed_masks[rows], axis=1, count=h * w).reshape(len(rows), h, w).astype(bool)

    def arrays(
        self, rows: np.ndarray | None = None, object_reduction: str = "mean", fields: Sequence[str] | None = None
    ) -> PredictionArrays:
        """:class:`PredictionArrays` of the given rows (all rows by default), maps read into memory.

        ``fields`` (a metric's or suite's ``fields``) leaves maps and masks unread unless it names
        ``anomaly_map`` / ``mask``: image- and object-level metrics never pay for the pixels.
        """
        rows = np.arange(len(self.table)) if rows is None else np.asarray(rows)
        wanted = None if fields is None else set(fields)
        part = self.table.iloc[rows]
        category, obj, view = (part[c].tolist() for c in ("category", "object", "view"))
        return PredictionArrays(
            object_reduction=object_reduction,
            score=part["pred_score"].to_numpy(np.float64),
            label=part["label"].to_numpy(np.int64),
            object_label=part["object_label"].to_numpy(np.int64),
            object_key=stable_keys(category, obj),
            view_key=stable_keys(category, obj, view),
            anomaly_map=np.array(self.maps[rows]) if wanted is None or "anomaly_map" in wanted else None,
            mask=self.masks(rows) if wanted is None or "mask" in wanted else None,
        )


def relative_to_root(path: str, root: str) -> str:
    """``path`` relative to ``root`` (POSIX) when it lies under it; else unchanged (empty, in-memory, elsewhere)."""
    if not path or "://" in path:
        return path
    try:
        return Path(path).resolve().relative_to(Path(root)).as_posix()
    except ValueError:
        return path


def resolve_from_root(path: str, root: str) -> str:
    if not path or "://" in path or Path(path).is_absolute():
        return path
    return str(Path(root) / path)


def read_table(path: Path) -> pd.DataFrame:
    """``predictions.csv`` with string columns kept as strings (``007`` stays ``"007"``, ``""`` stays ``""``)."""
    return pd.read_csv(path, dtype={c: str for c in STRING_COLUMNS}, keep_default_na=False, na_values={})


def _read_meta(path: Path) -> dict:
    try:
        meta = json.loads(path.read_text())
    except ValueError as err:  # JSONDecodeError, UnicodeDecodeError
        raise PredictionsError(f"{path}: not valid JSON ({err})") from err
    if not isinstance(meta, dict):
        raise PredictionsError(f"{path}: a JSON object expected, got {type(meta).__name__}")
    return meta


def _open_array(path: Path, dtypes: Sequence[str], ndim: int) -> np.ndarray:
    """``np.load(path, mmap_mode="r")``, refusing what the writer never writes (pickles, other shapes or dtypes)."""
    try:
        array = np.load(path, mmap_mode="r")
    except (ValueError, OSError, EOFError) as err:
        raise PredictionsError(f"{path}: not a readable .npy array ({' '.join(str(err).split())})") from err
    if array.dtype.name not in dtypes or array.ndim != ndim:
        raise PredictionsError(
            f"{path}: {array.dtype} array of shape {array.shape}, expected {ndim} dimensions of {' or '.join(dtypes)}"
        )
    return array


def _check_inside_root(table: pd.DataFrame, root: str, where: Path) -> None:
    """Refuse a relative path that climbs out of ``data_root``: the writer never stores one (it stores paths
    under the root relative, others absolute), and the figures would open it."""
    for column in ("path", "mask_path"):
        for row, value in enumerate(table[column]):
            if not value or "://" in value or Path(value).is_absolute():
                continue
            parts = Path(os.path.normpath(value)).parts
            if parts and parts[0] == "..":
                raise PredictionsError(
                    f"{where}: row {row} {column} {value!r} points outside data_root {root}; "
                    "predictions.csv was edited or is damaged"
                )


def load_predictions(directory: str | Path) -> Predictions:
    """Open a predictions directory written by :class:`PredictionWriter`; a missing, damaged or edited file is one
    :class:`PredictionsError` naming it, raised before any image the table names is opened."""
    directory = Path(directory)
    for name in (TABLE, MAPS, MASKS, META):
        if not (directory / name).is_file():
            raise IncompletePredictions(f"{directory / name} is missing: not a complete {FORMAT} directory")
    meta = _read_meta(directory / META)
    if meta.get("format") != FORMAT or meta.get("version") not in READABLE_VERSIONS:
        raise PredictionsError(
            f"{directory / META}: format {meta.get('format')!r} v{meta.get('version')}, expected {FORMAT!r} "
            f"v{' or v'.join(map(str, READABLE_VERSIONS))}"
        )
    try:
        table = read_table(directory / TABLE)
    except ValueError as err:  # pandas' ParserError / EmptyDataError, UnicodeDecodeError
        raise PredictionsError(f"{directory / TABLE}: not a readable predictions table ({err})") from err
    absent = [c for c in COLUMNS if c not in table.columns]
    if absent:
        raise PredictionsError(f"{directory / TABLE} lacks columns {absent}")
    for column in FLOAT_COLUMNS:  # strings are kept as written, so a missing value ("", "nan") is text here
        if not pd.api.types.is_numeric_dtype(table[column]):
            text = table[column].astype(str).str.strip()
            number = pd.to_numeric(text.where(~text.str.lower().isin(["", "nan"]), "nan"), errors="coerce")
            if not (number.isna() & ~text.str.lower().isin(["", "nan"])).any():
                table[column] = number
    not_numbers = [c for c in (*INT_COLUMNS, *FLOAT_COLUMNS) if not pd.api.types.is_numeric_dtype(table[c])]
    if not_numbers:
        raise PredictionsError(f"{directory / TABLE}: columns {not_numbers} hold values that are not numbers")
    if meta.get("version", 1) >= 2 and meta.get("data_root"):
        _check_inside_root(table, str(meta["data_root"]), directory / TABLE)
        for column in ("path", "mask_path"):
            table[column] = [resolve_from_root(v, meta["data_root"]) for v in table[column]]
    maps = _open_array(directory / MAPS, MAP_DTYPES, 3)
    masks = _open_array(directory / MASKS, ("uint8",), 2)
    if not len(table) == len(maps) == len(masks):
        raise PredictionsError(
            f"{directory}: {len(table)} table rows, {len(maps)} maps and {len(masks)} masks; they must agree"
        )
    if masks.shape[1] != (maps.shape[1] * maps.shape[2] + 7) // 8:
        raise PredictionsError(
            f"{directory / MASKS}: {masks.shape[1]} bytes per mask do not fit maps of {maps.shape[1:]}"
        )
    return Predictions(directory, table, meta)


def merge_shards(shards: Sequence[str | Path], directory: str | Path, dedupe: bool = True, chunk: int = 512) -> int:
    """Concatenate per-rank prediction directories into ``directory``; returns dropped duplicates.

    Under DDP the sampler pads ranks to equal length by repeating images; with ``dedupe`` only
    the first copy of each (path, category, object, view, illumination) is kept.
    """
    parts = [load_predictions(s) for s in shards]
    shapes = {p.map_shape for p in parts}
    if len(shapes) > 1:
        raise MetricInputError(f"prediction shards have different map sizes: {sorted(shapes)}")
    directory = Path(directory)
    directory.mkdir(parents=True, exist_ok=True)
    tables = [p.table.assign(_shard=i, _row=np.arange(len(p.table))) for i, p in enumerate(parts)]
    table = pd.concat(tables, ignore_index=True)
    keep = ~table.duplicated(subset=list(STRING_COLUMNS), keep="first") if dedupe else np.ones(len(table), bool)
    dropped = int((~np.asarray(keep)).sum())
    table = table[np.asarray(keep)].reset_index(drop=True)
    maps = NpyStreamWriter(directory / MAPS, parts[0].maps.dtype, parts[0].map_shape)
    masks = NpyStreamWriter(directory / MASKS, np.uint8, parts[0].packed_masks.shape[1:])
    for i, part in enumerate(parts):
        rows = table.loc[table["_shard"] == i, "_row"].to_numpy()
        for start in range(0, len(rows), chunk):
            maps.append(part.maps[rows[start : start + chunk]])
            masks.append(part.packed_masks[rows[start : start + chunk]])
    maps.close()
    masks.close()
    table = table.drop(columns=["_shard", "_row"])
    table["index"] = np.arange(len(table))
    root = parts[0].meta.get("data_root")
    if root:  # the shards were read with resolved paths: store them relative again
        for column in ("path", "mask_path"):
            table[column] = [relative_to_root(v, root) for v in table[column]]
    table.to_csv(directory / TABLE, index=False)
    meta = dict(parts[0].meta, num_images=len(table), merged_from=len(parts), duplicates_dropped=dropped)
    (directory / META).write_text(json.dumps(meta, indent=2))
    parts.clear()  # drop the memory maps before removing their files
    for shard in shards:
        shutil.rmtree(shard, ignore_errors=True)
    return dropped
