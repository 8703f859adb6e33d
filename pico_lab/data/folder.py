"""Reader for MVTec-AD-style folders (one image per object, no views or illuminations).

Layout (MVTec AD, Bergmann et al. 2019)::

    <root>/<category>/train/good/000.png
    <root>/<category>/test/good/000.png
    <root>/<category>/test/<defect>/000.png
    <root>/<category>/ground_truth/<defect>/000_mask.png

Images under ``test/<defect>`` are anomalous (label 1, directory semantics) and need a mask; each
image is its own object (``<defect>/<stem>``), so object-level metrics equal image-level ones.
The same problem reporting as the M2AD reader applies (:mod:`pico_lab.data.errors`).
"""

from __future__ import annotations

from pathlib import Path

from pico_lab.data.datamodule import RecordDataModule
from pico_lab.data.errors import DataError, ProblemLog
from pico_lab.data.files import FileCheckError, list_dir, png_size
from pico_lab.data.records import SampleRecord, read_mask, undecodable
from pico_lab.registry import register

EXTENSIONS = (".png", ".jpg", ".jpeg")


def _images(directory: Path, problems: ProblemLog, verify: str) -> dict[str, tuple[Path, tuple[int, int] | None]]:
    """stem -> (path, size) of the usable images in ``directory``."""
    entries, bad = list_dir(directory)
    for path, kind, message in bad:
        problems.report(kind, path, message)
    out = {}
    for entry in entries:
        suffix = entry.path.suffix.lower()
        if entry.is_dir or suffix not in EXTENSIONS:
            problems.report("stray_file", entry.path, f"unexpected {'directory' if entry.is_dir else 'file'}; "
                            f"expected only images ({', '.join(EXTENSIONS)})")
            continue
        size = None
        try:
            if suffix == ".png" and verify != "none":
                size = png_size(entry.path)
            elif entry.path.stat().st_size == 0:
                raise FileCheckError("empty_file", "file is empty (0 bytes)")
        except FileCheckError as err:
            problems.report(err.kind, entry.path, f"{err}; expected a valid image")
            continue
        out[entry.path.stem] = (entry.path, size)
    if verify == "full":  # decode now (threads), not in a loader worker mid-run
        bad = undecodable([str(path) for path, _ in out.values()])
        for stem, (path, _) in list(out.items()):
            if str(path) in bad:
                problems.report("unreadable", path, f"{bad[str(path)]}; expected a valid image")
                del out[stem]
    return out


def scan_folder(
    root: str | Path, categories: list[str] | None = None, verify: str = "header", on_error: str = "raise"
) -> tuple[list[SampleRecord], list[SampleRecord]]:
    """(train records, test records) of an MVTec-style root."""
    root = Path(root)
    problems = ProblemLog(on_error, f"folder reader ({root})")
    if not root.is_dir():
        raise DataError(f"folder root {root} does not exist; expected <root>/<category>/train/good/*.png")
    if not categories:
        entries, _ = list_dir(root)
        categories = [e.name for e in entries if e.is_dir and not e.name.startswith((".", "_"))]
    train: list[SampleRecord] = []
    test: list[SampleRecord] = []
    for category in categories:
        cdir = root / category
        good_dir = cdir / "train" / "good"
        if not good_dir.is_dir():
            raise DataError(f"{good_dir} does not exist; expected <root>/{category}/train/good/*.png")
        for stem, (path, _) in sorted(_images(good_dir, problems, verify).items()):
            train.append(SampleRecord(str(path), category, f"train/{stem}", "", "", 0, 0))
        test_dir = cdir / "test"
        if not test_dir.is_dir():
            raise DataError(f"{test_dir} does not exist; expected <root>/{category}/test/<good|defect>/*.png")
        entries, bad = list_dir(test_dir)
        for path, kind, message in bad:
            problems.report(kind, path, message)
        for entry in entries:
            if not entry.is_dir:
                problems.report("stray_file", entry.path, "unexpected file; expected test/<good|defect>/ directories")
                continue
            defect = entry.name
            for stem, (path, size) in sorted(_images(entry.path, problems, verify).items()):
                if defect == "good":
                    test.append(SampleRecord(str(path), category, f"good/{stem}", "", "", 0, 0))
                    continue
                mask = cdir / "ground_truth" / defect / f"{stem}_mask.png"
                if not mask.is_file():
                    problems.report("missing_mask", mask, f"no mask for anomalous image {path}; expected {mask}")
                    continue
                try:
                    mask_size = png_size(mask)
                    read_mask(str(mask))
                except FileCheckError as err:
                    problems.report(err.kind, mask, f"{err}; expected a valid mask PNG")
                    continue
                except DataError as err:
                    problems.report("unreadable", mask, str(err))
                    continue
                if size is not None and mask_size != size:
                    problems.report("wrong_size", mask, f"mask is {mask_size[0]}x{mask_size[1]} but {path.name} is "
                                    f"{size[0]}x{size[1]}; expected the same size")
                    continue
                test.append(SampleRecord(str(path), category, f"{defect}/{stem}", "", "", 1, 1, str(mask)))
    problems.finish()
    return train, test


@register("datamodule", "folder")
class FolderDataModule(RecordDataModule):
    """MVTec-style folders; validation images are drawn from ``train/good``.

    ``verify``: as the M2AD reader's (``full``, the default, decodes every image at setup).
    """

    def __init__(self, root: str, categories: list[str] | None = None, verify: str = "full",
                 on_error: str = "raise", **loader_kwargs) -> None:
        super().__init__(**loader_kwargs)
        self.root = str(root)
        self.categories = list(categories) if categories else None
        self.verify = verify
        self.on_error = on_error

    def describe(self) -> str:
        return f"folder reader ({self.root})"

    def build_splits(self) -> tuple[list[SampleRecord], list[SampleRecord]]:
        return scan_folder(self.root, self.categories, self.verify, self.on_error)
