"""Cheap checks of image files before any decoding: PNG signature, header size, trailer.

A PNG starts with an 8-byte signature and an IHDR chunk holding width and height, and ends with
an IEND chunk (PNG spec, W3C REC-PNG sec. 5.2-5.6). Reading the first 24 and last 12 bytes finds
empty, non-PNG and truncated files without decoding them (a file with bytes after its IEND is read
whole once, to tell trailing data from truncation). Damaged pixel data needs a decode:
:func:`pico_lab.data.records.undecodable`. Listing a directory resolves every
entry, so a symlink loop is reported as such instead of hanging or crashing a walk.
"""

from __future__ import annotations

import errno
import os
import struct
from dataclasses import dataclass
from pathlib import Path

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
PNG_IEND = b"\x00\x00\x00\x00IEND\xaeB`\x82"


class FileCheckError(Exception):
    """A file that cannot be used; ``kind`` is a short problem name."""

    def __init__(self, kind: str, message: str) -> None:
        super().__init__(message)
        self.kind = kind


def png_size(path: Path, check_end: bool = True) -> tuple[int, int]:
    """(width, height) from a PNG's IHDR; raises :class:`FileCheckError` for empty/non-PNG/truncated."""
    try:
        with open(path, "rb") as handle:
            head = handle.read(24)
            if not head:
                raise FileCheckError("empty_file", "file is empty (0 bytes); expected a PNG image")
            if head[:8] != PNG_SIGNATURE or head[12:16] != b"IHDR":
                raise FileCheckError("unreadable", "not a PNG file (bad signature or header)")
            if len(head) < 24:  # found by tests/test_fuzz_and_numerics.py
                raise FileCheckError("truncated", "PNG is truncated (header shorter than 24 bytes)")
            width, height = struct.unpack(">II", head[16:24])
            if check_end:
                handle.seek(0, os.SEEK_END)
                if handle.tell() < 45:
                    raise FileCheckError("truncated", "PNG is truncated (shorter than a minimal PNG)")
                handle.seek(-12, os.SEEK_END)
                if handle.read(12) != PNG_IEND:
                    # Bytes after IEND are ignored by decoders (some tools append metadata): only a
                    # file without any IEND chunk is truncated; verify=full decodes it either way.
                    handle.seek(0)
                    if PNG_IEND not in handle.read():
                        raise FileCheckError("truncated", "PNG is truncated (no IEND chunk)")
    except OSError as err:
        raise FileCheckError("unreadable", f"cannot read file ({err.strerror or err})") from err
    if width == 0 or height == 0:
        raise FileCheckError("unreadable", f"PNG header gives an empty image ({width}x{height})")
    return width, height


@dataclass(frozen=True)
class Entry:
    name: str
    path: Path
    is_dir: bool


def list_dir(path: Path) -> tuple[list[Entry], list[tuple[Path, str, str]]]:
    """Entries of ``path`` sorted by name, plus (path, kind, message) for entries that cannot be resolved."""
    entries, bad = [], []
    with os.scandir(path) as it:
        items = sorted(it, key=lambda e: e.name)
    for item in items:
        full = Path(item.path)
        try:
            os.stat(full)  # follows symlinks; raises ELOOP for a loop
        except OSError as err:
            if err.errno == errno.ELOOP:
                bad.append((full, "symlink_loop", "symbolic link loop; expected a file or directory"))
            else:
                bad.append((full, "unreadable", f"cannot stat ({err.strerror or err}); dangling symlink?"))
            continue
        is_dir = os.path.isdir(full) if item.is_symlink() else item.is_dir()
        if item.is_symlink() and is_dir:
            real = full.resolve()
            if real == Path(path).resolve() or Path(path).resolve().is_relative_to(real):
                bad.append((full, "symlink_loop", f"symbolic link to its own ancestor {real}"))
                continue
        entries.append(Entry(item.name, full, is_dir))
    return entries, bad
