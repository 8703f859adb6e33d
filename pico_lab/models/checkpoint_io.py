"""Atomic checkpoint writes: a kill during a save never leaves a truncated file at the final path.

Lightning's default writer streams straight into the target file. This plugin writes to a
temporary file in the same directory, fsyncs it and renames it over the target (``os.replace`` is
atomic on POSIX), so ``last.ckpt`` is always either the previous or the new complete checkpoint.
A write that fails (disk full, quota, I/O error) removes the temporary file and ends as one
:class:`~pico_lab.errors.StorageError` line naming the file and the space left, not torch's
``[enforce fail at inline_container.cc] unexpected pos``.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import torch
from lightning.pytorch.plugins.io import TorchCheckpointIO

from pico_lab.atomic_files import fsync_directory
from pico_lab.errors import StorageError


def _is_write_failure(err: BaseException) -> bool:
    """An ``OSError``, or torch's zip writer failing (it replaces the ``OSError`` of the file by a RuntimeError)."""
    text = str(err)
    return isinstance(err, OSError) or (
        isinstance(err, RuntimeError) and ("inline_container" in text or "PytorchStreamWriter" in text)
    )


@contextmanager
def checkpoint_write(path: str | os.PathLike) -> Iterator[None]:
    """A failed write of the checkpoint ``path`` as one :class:`StorageError` (other errors pass unchanged)."""
    try:
        yield
    except (OSError, RuntimeError) as err:
        if isinstance(err, StorageError) or not _is_write_failure(err):
            raise
        raise StorageError.of(path, err) from err


def atomic_save(obj: Any, path: str | os.PathLike) -> None:
    path = Path(path)
    tmp = None
    try:
        with checkpoint_write(path):
            path.parent.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
            with os.fdopen(fd, "wb") as handle:
                torch.save(obj, handle)
                handle.flush()
                os.fsync(handle.fileno())
            os.replace(tmp, path)
            fsync_directory(path.parent)
    except BaseException:
        if tmp is not None:
            Path(tmp).unlink(missing_ok=True)
        raise


class AtomicCheckpointIO(TorchCheckpointIO):
    def save_checkpoint(self, checkpoint: dict, path: str | os.PathLike, storage_options: Any = None) -> None:
        atomic_save(checkpoint, path)
