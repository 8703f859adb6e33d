"""Crash-safe file writing: generated data sets (PiCo-Sim), their manifests and checkpoints.

Every file is written to ``<name>.tmp`` in the same directory and then moved onto its final name
with ``os.replace`` (atomic on POSIX), so an interrupted run never leaves a half-written PNG under
a name that a reader would take as valid; leftover ``.tmp`` files are removed on the next run.
The data is fsynced before the rename and the directory after it, so once a write returns the file
survives a power cut: a manifest or progress record written after it never lists a file that is lost.
The sha256 of every written file is returned for the manifest.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

import numpy as np

TMP_SUFFIX = ".tmp"


def write_bytes_atomic(path: Path, data: bytes) -> str:
    """Write ``data`` to ``path`` atomically; returns its sha256 (hex)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + TMP_SUFFIX)
    with open(tmp, "wb") as handle:
        handle.write(data)
        handle.flush()
        os.fsync(handle.fileno())
    os.replace(tmp, path)
    fsync_directory(path.parent)
    return hashlib.sha256(data).hexdigest()


def fsync_directory(directory: Path) -> None:
    """Make a rename into ``directory`` durable (POSIX; Windows cannot open a directory, nor needs to)."""
    if os.name != "posix":
        return
    fd = os.open(directory, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def encode_png(image: np.ndarray, compression: int = 1) -> bytes:
    """PNG bytes of an ``(H, W)`` or ``(H, W, 3)`` RGB uint8 array (deterministic for a fixed level)."""
    import cv2

    if image.dtype != np.uint8 or image.ndim not in (2, 3):
        raise ValueError(f"encode_png expects a uint8 (H, W) or (H, W, 3) array, got {image.dtype} {image.shape}")
    array = image[..., ::-1] if image.ndim == 3 else image  # OpenCV writes BGR
    ok, buffer = cv2.imencode(".png", np.ascontiguousarray(array), [cv2.IMWRITE_PNG_COMPRESSION, int(compression)])
    if not ok:
        raise OSError("OpenCV could not encode a PNG")
    return buffer.tobytes()


def write_png_atomic(path: Path, image: np.ndarray, compression: int = 1) -> str:
    """Encode ``image`` (RGB) as PNG and write it atomically; returns the file's sha256."""
    return write_bytes_atomic(path, encode_png(image, compression))


def write_json_atomic(path: Path, payload: dict, indent: int | None = 1) -> str:
    """Write ``payload`` as JSON (sorted keys, so the bytes are reproducible) atomically."""
    text = json.dumps(payload, indent=indent, sort_keys=True) + "\n"
    return write_bytes_atomic(path, text.encode())


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for chunk in iter(lambda: handle.read(1 << 20), b""):
            digest.update(chunk)
    return digest.hexdigest()


def remove_stale_temp(root: Path) -> int:
    """Delete ``*.tmp`` files left under ``root`` by an interrupted run; returns how many."""
    count = 0
    for dirpath, _, filenames in os.walk(root):
        for name in filenames:
            if name.endswith(TMP_SUFFIX):
                os.remove(os.path.join(dirpath, name))
                count += 1
    return count
