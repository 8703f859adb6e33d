"""Shrink a committed PNG figure to at most 300 KB, in place: a 256-colour palette (Floyd-Steinberg dither, so
heat maps keep their gradients), downscaled in 10 % steps until it fits.

    python scripts/shrink_figure.py FIGURE.png [FIGURE.png ...]

Figures are committed only where a page shows them (tests/test_repository_files.py checks the size).
"""

from __future__ import annotations

import io
import sys
from pathlib import Path

from PIL import Image

MAX_BYTES = 300_000
MIN_SCALE = 0.3  # below this a figure is no longer legible: say so instead


def shrunk(image: Image.Image, scale: float) -> bytes:
    rgb = image.convert("RGB")
    if scale < 1.0:
        size = (round(rgb.width * scale), round(rgb.height * scale))
        rgb = rgb.resize(size, Image.Resampling.LANCZOS)
    palette = rgb.quantize(colors=256, method=Image.Quantize.MEDIANCUT, dither=Image.Dither.NONE)
    buffer = io.BytesIO()
    rgb.quantize(palette=palette, dither=Image.Dither.FLOYDSTEINBERG).save(buffer, "PNG", optimize=True)
    return buffer.getvalue()


def shrink(path: Path) -> str:
    if path.stat().st_size <= MAX_BYTES:
        return f"{path}: {path.stat().st_size:,} bytes, left as it is"
    image = Image.open(path)
    scale = 1.0
    while scale >= MIN_SCALE:
        data = shrunk(image, scale)
        if len(data) <= MAX_BYTES:
            path.write_bytes(data)
            return f"{path}: {image.width}x{image.height} -> {scale:.0%}, {len(data):,} bytes"
        scale -= 0.1
    raise SystemExit(f"{path}: over {MAX_BYTES:,} bytes even at {MIN_SCALE:.0%} of its size: split the figure")


if __name__ == "__main__":
    if len(sys.argv) < 2:
        raise SystemExit(__doc__.strip().splitlines()[2].strip())
    for name in sys.argv[1:]:
        print(shrink(Path(name)))
