"""Write a ``.npy`` file row block by row block, without knowing the row count in advance.

The file is a standard NumPy ``.npy`` (format 1.0, NEP 1): a fixed-size header (padded with
spaces, as the format allows, to :data:`HEADER_BYTES`) followed by C-order data. Rows are
appended as they arrive; :meth:`NpyStreamWriter.close` rewrites the header in place with the
final shape, so readers (``np.load(path, mmap_mode="r")``) need nothing but NumPy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

HEADER_BYTES = 256  # magic (6) + version (2) + length (2) + dict text; a multiple of 64 as the format asks
_MAGIC = b"\x93NUMPY\x01\x00"


def _header(dtype: np.dtype, shape: tuple[int, ...]) -> bytes:
    text = f"{{'descr': {np.lib.format.dtype_to_descr(dtype)!r}, 'fortran_order': False, 'shape': {shape!r}, }}"
    room = HEADER_BYTES - len(_MAGIC) - 2
    if len(text) + 1 > room:
        raise ValueError(f"npy header for shape {shape} does not fit in {HEADER_BYTES} bytes")
    text = text.ljust(room - 1) + "\n"
    return _MAGIC + room.to_bytes(2, "little") + text.encode("latin1")


class NpyStreamWriter:
    """Append (B, *row_shape) blocks of ``dtype`` to ``path``; ``close()`` fixes the header."""

    def __init__(self, path: str | Path, dtype: str | np.dtype, row_shape: tuple[int, ...]) -> None:
        self.path = Path(path)
        self.dtype = np.dtype(dtype)
        self.row_shape = tuple(int(s) for s in row_shape)
        self.rows = 0
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._file = self.path.open("wb")
        self._file.write(_header(self.dtype, (0, *self.row_shape)))

    def append(self, block: np.ndarray) -> None:
        block = np.ascontiguousarray(block, dtype=self.dtype)
        if tuple(block.shape[1:]) != self.row_shape:
            raise ValueError(f"{self.path.name}: rows of shape {self.row_shape} expected, got block {block.shape}")
        self._file.write(block.tobytes())
        self.rows += int(block.shape[0])

    def close(self) -> Path:
        if not self._file.closed:
            self._file.seek(0)
            self._file.write(_header(self.dtype, (self.rows, *self.row_shape)))
            self._file.close()
        return self.path

    def discard(self) -> None:
        """Close and delete the file unfinished (a failed run): its header must not count the rows written so far."""
        try:
            self._file.close()
        except OSError:  # the buffered rest cannot be written either (disk full): the file goes anyway
            pass
        self.path.unlink(missing_ok=True)
