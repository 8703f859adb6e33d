"""Sample records (one image on disk and its labels) and the dataset that decodes them.

A record names the image, its mask (if any) and every batch field of :mod:`pico_lab.data.batch`;
:class:`ImageDataset` decodes with OpenCV, converts to RGB in [0, 1], resizes the image to the model
size (area interpolation when shrinking, bilinear when enlarging) and the mask to the evaluation
size with nearest-neighbour interpolation, as M2AD's protocol does (masks at 256, nearest).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import cv2
import numpy as np
import torch
from torch.utils.data import Dataset

from pico_lab.data.errors import DataError


@dataclass(frozen=True)
class SampleRecord:
    path: str
    category: str
    object: str  # unique within the category, e.g. "Good/003" or "NG/041"
    view: str  # "A000".. ("" when the data set has no views)
    illumination: str  # "I01".. ("" when none)
    label: int  # image-level anomaly: the view's mask is non-empty
    object_label: int  # object-level anomaly
    mask_path: str = ""


def _size(value: int | tuple[int, int] | list[int]) -> tuple[int, int]:
    """(height, width) from an int or a pair."""
    if isinstance(value, int):
        return value, value
    if len(value) != 2:
        raise ValueError(f"a size is an int or [height, width], got {value!r}")
    return int(value[0]), int(value[1])


def read_rgb(path: str) -> np.ndarray:
    image = cv2.imread(path, cv2.IMREAD_COLOR)
    if image is None:
        raise DataError(f"{path}: cannot decode image (corrupt or not an image); expected an RGB PNG")
    return image[..., ::-1]


def read_mask(path: str) -> np.ndarray:
    """Binary mask (bool); any non-zero pixel is anomalous (M2AD: ``np.sum(mask) > 0``)."""
    mask = cv2.imread(path, cv2.IMREAD_GRAYSCALE)
    if mask is None:
        raise DataError(f"{path}: cannot decode mask (corrupt or not an image); expected a grey PNG")
    return mask > 0


def _decode_error(path: str) -> str | None:
    try:
        ok = cv2.imread(path, cv2.IMREAD_COLOR) is not None
    except cv2.error as err:  # e.g. an image beyond OpenCV's size limits
        return f"cannot decode image ({err.msg or err})"
    return None if ok else "cannot decode image (damaged pixel data, or not an image)"


def undecodable(paths: list[str], threads: int | None = None) -> dict[str, str]:
    """{path: reason} for the images the loader could not decode: a setup-time check with its decoder.

    A header check cannot see damaged pixel data; unchecked, a loader worker crashes on its first
    read, possibly in the test split after all of training. OpenCV releases the GIL while decoding,
    so one thread per core scales (PNG decoding is CPU-bound).
    """
    if threads is None:
        cores = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else range(os.cpu_count() or 1)
        threads = min(8, len(cores))
    if threads <= 1 or len(paths) < 2:
        results = [_decode_error(p) for p in paths]
    else:
        with ThreadPoolExecutor(threads) as pool:
            results = list(pool.map(_decode_error, paths))
    return {path: reason for path, reason in zip(paths, results) if reason}


def resize_image(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    h, w = size
    if image.shape[:2] == (h, w):
        return image
    shrink = image.shape[0] > h or image.shape[1] > w
    return cv2.resize(image, (w, h), interpolation=cv2.INTER_AREA if shrink else cv2.INTER_LINEAR)


class ImageDataset(Dataset):
    """Decodes records into batch dicts (named fields of :mod:`pico_lab.data.batch`)."""

    def __init__(self, records: list[SampleRecord], image_size: int | tuple[int, int] = 256,
                 mask_size: int | tuple[int, int] = 256) -> None:
        self.records = list(records)
        self.image_size = _size(image_size)
        self.mask_size = _size(mask_size)

    def __len__(self) -> int:
        return len(self.records)

    def load(self, record: SampleRecord) -> dict:
        image = resize_image(read_rgb(record.path), self.image_size)
        # numpy, not torch ops: torch's intra-op thread pool makes tiny ops slow in the main process
        chw = np.ascontiguousarray(image.transpose(2, 0, 1), dtype=np.float32)
        tensor = torch.from_numpy(chw * np.float32(1 / 255))
        h, w = self.mask_size
        if record.mask_path:
            mask = read_mask(record.mask_path).astype(np.uint8)
            if mask.shape != (h, w):
                mask = cv2.resize(mask, (w, h), interpolation=cv2.INTER_NEAREST)
            mask_tensor = torch.from_numpy(mask.astype(np.float32)[None])
        else:
            mask_tensor = torch.from_numpy(np.zeros((1, h, w), np.float32))
        return {
            "image": tensor,
            "mask": mask_tensor,
            "label": torch.tensor(record.label, dtype=torch.int64),
            "object_label": torch.tensor(record.object_label, dtype=torch.int64),
            "category": record.category,
            "object": record.object,
            "view": record.view,
            "illumination": record.illumination,
            "path": record.path,
            "mask_path": record.mask_path,
        }

    def __getitem__(self, index: int) -> dict:
        return self.load(self.records[index])
