"""Contact sheets: one PNG per class showing what the rendered set contains.

Rows are illuminations, columns are views; the upper block is a normal object, the lower block an
NG object whose ground-truth mask is outlined in red (views without an outline do not see the
defect). Thumbnails are read back from the written files, so the sheet shows exactly the data.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from pico_lab.atomic_files import write_png_atomic


def _label(image: np.ndarray, text: str) -> None:
    cv2.putText(image, text, (3, 12), cv2.FONT_HERSHEY_SIMPLEX, 0.35, (255, 255, 255), 1, cv2.LINE_AA)


def _block(root: Path, record: dict, views: list[str], rigs: list[str], thumb: int) -> np.ndarray:
    category, status, name = record["category"], record["status"], record["object"]
    rows = []
    for rig in rigs:
        row = []
        for view in views:
            image = cv2.imread(str(root / category / status / name / f"{view}_{rig}.png"), cv2.IMREAD_COLOR)
            image = cv2.resize(image[..., ::-1], (thumb, thumb), interpolation=cv2.INTER_AREA).copy()
            if status == "NG":
                mask = cv2.imread(str(root / category / "GT" / name / f"{view}_mask.png"), cv2.IMREAD_GRAYSCALE)
                mask = cv2.resize(mask, (thumb, thumb), interpolation=cv2.INTER_NEAREST)
                contours, _ = cv2.findContours((mask > 0).astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
                cv2.drawContours(image, contours, -1, (255, 40, 40), 1)
            _label(image, f"{status}/{name} {view} {rig}")
            row.append(image)
        rows.append(np.concatenate(row, axis=1))
    return np.concatenate(rows, axis=0)


def write_contact_sheet(root: Path, category: str, records: list[dict], cfg, thumb: int = 128) -> Path:
    """Write ``<root>/_contact_sheets/<category>.png`` (first Good object, first NG object)."""
    views = [v["view"] for v in records[0]["views"]]
    rigs = list(cfg.illuminations)
    blocks = [_block(root, next(r for r in records if r["status"] == "Good"), views, rigs, thumb)]
    ng = [r for r in records if r["status"] == "NG"]
    if ng:
        blocks.append(np.full((4, blocks[0].shape[1], 3), 255, np.uint8))
        blocks.append(_block(root, ng[0], views, rigs, thumb))
    path = Path(root) / "_contact_sheets" / f"{category}.png"
    write_png_atomic(path, np.concatenate(blocks, axis=0), compression=3)
    return path
