"""Reader for the M2AD on-disk layout (the real benchmark and PiCo-Sim share it).

Layout and protocol, as in M2AD's official metadata code (hustCYQ/M2AD, ``gen_metadata/m2ad.py``)::

    <root>/<Class>/Good/<object>/A000_I01.png     view = name[1:4], illumination = name[6:8]
    <root>/<Class>/NG/<object>/A030_I07.png
    <root>/<Class>/GT/<object>/A030_mask.png      one mask per view, shared by its illuminations

- Split per class: sort the Good object names, ``random.seed(42); random.shuffle``, the first
  ``int(0.6 * n)`` Good objects are train; test = the remaining Good objects + all NG objects.
- ``image_anomaly`` = the view's mask exists and has a non-zero pixel; ``object_anomaly`` = NG.
- Classes are the sub-directories of the root (names starting with ``_`` or ``.`` are not classes:
  PiCo-Sim keeps its contact sheets and progress records there); files at the root are ignored.

Every problem (missing class or views, stray or misnamed files, empty/truncated/undecodable PNGs,
masks whose size differs from their images, symlink loops, masks without an NG object) is reported
with its path; ``on_error="skip"`` drops what cannot be labelled and logs counts and names instead.
The split is fixed before anything is skipped, so a skipped object leaves only its own side.
Object names are reported as ``Good/<name>`` or ``NG/<name>`` so equal names never merge.
"""

from __future__ import annotations

import json
import logging
import random
import re
from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path

from pico_lab.data.datamodule import RecordDataModule
from pico_lab.data.errors import DataError, ProblemLog
from pico_lab.data.files import FileCheckError, list_dir, png_size
from pico_lab.data.records import SampleRecord, read_mask, undecodable
from pico_lab.errors import ConfigError
from pico_lab.registry import register

log = logging.getLogger(__name__)

IMAGE_NAME = re.compile(r"^A(\d{3})_I(\d{2})\.png$")
MASK_NAME = re.compile(r"^A(\d{3})_mask\.png$")
STATUSES = ("Good", "NG")
VERIFY = ("none", "header", "full")


@dataclass
class _Object:
    category: str
    status: str
    name: str
    images: dict[tuple[str, str], tuple[Path, tuple[int, int] | None]] = field(default_factory=dict)
    masks: dict[str, tuple[Path, bool]] = field(default_factory=dict)  # view -> (path, non-empty)
    has_gt_dir: bool = False
    named: bool = False  # holds an A###_I##.png name (usable or not, any view): an object of the split
    rejected: set[tuple[str, str]] = field(default_factory=set)  # images present but reported unusable


def official_split(good_names: list[str], train_ratio: float = 0.6, seed: int = 42) -> tuple[list[str], list[str]]:
    """M2AD's split of Good objects: sorted, shuffled with ``random.seed(seed)``, first ``int(n * ratio)`` train.

    ``random.Random(seed).shuffle`` draws exactly what ``random.seed(seed); random.shuffle`` draws.
    """
    names = sorted(good_names)
    random.Random(seed).shuffle(names)
    cut = int(len(names) * train_ratio)
    return names[:cut], names[cut:]


def _lights_named(category_dir: Path) -> set[str]:
    """The lights named by the image files of a class's objects (unreadable directories are the scan's to report)."""
    lights: set[str] = set()
    for status in STATUSES:
        try:
            objects, _ = list_dir(category_dir / status)
        except OSError:
            continue
        for entry in (e for e in objects if e.is_dir):
            try:
                names, _ = list_dir(entry.path)
            except OSError:
                continue
            lights.update(f"I{m.group(2)}" for e in names if (m := IMAGE_NAME.match(e.name)))
    return lights


def _dirs(path: Path, problems: ProblemLog, what: str) -> list:
    entries, bad = list_dir(path)
    for bad_path, kind, message in bad:
        problems.report(kind, bad_path, message)
    out = []
    for entry in entries:
        if entry.is_dir:
            out.append(entry)
        else:
            problems.report("stray_file", entry.path, f"unexpected file; expected only {what} directories here")
    return out


class M2ADScanner:
    """Scans one M2AD-layout root into per-object image/mask tables, reporting every problem."""

    def __init__(self, root: Path, views: list[str] | None, illuminations: list[str] | None, verify: str,
                 require_masks: bool, problems: ProblemLog) -> None:
        if verify not in VERIFY:
            raise ValueError(f"verify must be one of {VERIFY}, got {verify!r}")
        self.root = Path(root)
        self.views = set(views) if views else None
        self.illuminations = set(illuminations) if illuminations else None
        self.verify = verify
        self.require_masks = require_masks
        self.problems = problems

    def categories(self) -> list[str]:
        if not self.root.is_dir():
            raise DataError(f"M2AD root {self.root} does not exist or is not a directory; expected "
                            "<root>/<Class>/{Good,NG,GT}/<object>/A000_I01.png")
        entries, bad = list_dir(self.root)
        for bad_path, kind, message in bad:
            self.problems.report(kind, bad_path, message)
        names = [e.name for e in entries if e.is_dir and not e.name.startswith(("_", "."))]
        if not names:
            raise DataError(f"M2AD root {self.root} holds no class directories; expected <root>/<Class>/Good/...")
        return names

    def _wanted(self, view: str, light: str | None) -> bool:
        return (self.views is None or view in self.views) and (
            light is None or self.illuminations is None or light in self.illuminations
        )

    def _check(self, path: Path, kind: str) -> tuple[int, int] | None:
        """Size of a PNG from its header ((0, 0) when verify=none); reports and returns None on problems."""
        if self.verify == "none":
            return (0, 0)
        try:
            return png_size(path)
        except FileCheckError as err:
            self.problems.report(err.kind, path, f"{err}; expected a valid {kind} PNG")
        return None

    def _decode(self, objects: list[_Object]) -> None:
        """verify=full: decode every image the split will read now (threads), dropping and reporting failures."""
        bad = undecodable([str(path) for obj in objects for path, _ in obj.images.values()])
        for obj in objects:
            for key, (path, _) in list(obj.images.items()):
                if str(path) in bad:
                    self.problems.report("unreadable", path, f"{bad[str(path)]}; expected a valid image PNG")
                    del obj.images[key]
                    obj.rejected.add(key)

    def _scan_object(self, obj: _Object, directory: Path) -> None:
        entries, bad = list_dir(directory)
        for bad_path, kind, message in bad:
            self.problems.report(kind, bad_path, message)
        for entry in entries:
            match = IMAGE_NAME.match(entry.name)
            if entry.is_dir:
                self.problems.report("stray_dir", entry.path, "unexpected directory; expected only A###_I##.png images")
                continue
            if not match:
                kind = "bad_name" if entry.name.lower().endswith(".png") else "stray_file"
                self.problems.report(kind, entry.path, "file name does not parse; expected A<view:3 digits>_I<light:2"
                                     " digits>.png, e.g. A030_I07.png")
                continue
            obj.named = True
            view, light = f"A{match.group(1)}", f"I{match.group(2)}"
            if not self._wanted(view, light):
                continue
            size = self._check(entry.path, "image")
            if size is not None:
                obj.images[(view, light)] = (entry.path, size)
            else:
                obj.rejected.add((view, light))

    def _scan_masks(self, obj: _Object, directory: Path) -> None:
        entries, bad = list_dir(directory)
        for bad_path, kind, message in bad:
            self.problems.report(kind, bad_path, message)
        sizes_by_view = defaultdict(set)
        for (view, _), (_, size) in obj.images.items():
            sizes_by_view[view].add(size)
        for entry in entries:
            match = MASK_NAME.match(entry.name)
            if entry.is_dir or not match:
                self.problems.report("bad_name" if entry.name.lower().endswith(".png") else "stray_file", entry.path,
                                     "expected a mask named A<view:3 digits>_mask.png, e.g. A030_mask.png")
                continue
            view = f"A{match.group(1)}"
            if not self._wanted(view, None):
                continue
            if view not in sizes_by_view:
                self.problems.report("orphan_mask", entry.path, f"mask for view {view} but NG/{obj.name} has no "
                                     f"images of that view; expected NG/{obj.name}/{view}_I##.png")
                continue
            try:
                size = png_size(entry.path)
                mask = read_mask(str(entry.path))
            except FileCheckError as err:
                self.problems.report(err.kind, entry.path, f"{err}; expected a valid mask PNG")
                obj.images = {k: v for k, v in obj.images.items() if k[0] != view}  # unlabelled: drop the view
                continue
            except DataError as err:
                self.problems.report("unreadable", entry.path, str(err))
                obj.images = {k: v for k, v in obj.images.items() if k[0] != view}
                continue
            image_sizes = sizes_by_view[view] - {(0, 0)}
            if image_sizes and size not in image_sizes:
                sizes = ", ".join(f"{w}x{h}" for w, h in sorted(image_sizes))
                self.problems.report("wrong_size", entry.path, f"mask is {size[0]}x{size[1]} but the {view} images of "
                                     f"NG/{obj.name} are {sizes}; expected the same size")
                obj.images = {k: v for k, v in obj.images.items() if k[0] != view}
                continue
            obj.masks[view] = (entry.path, bool(mask.any()))

    def scan_category(self, category: str) -> tuple[list[_Object], list[str]]:
        """All objects of a class (after problems were reported) and the names of its Good objects.

        The Good names, which fix the official split, are taken before anything is skipped: every Good
        directory holding an image file name counts, however damaged its files, so skipping an object
        never moves another. A directory without any image name is not an object (it is reported):
        counting it would reshuffle every other object, as ``random.shuffle`` depends on the length.
        """
        cdir = self.root / category
        if not cdir.is_dir():
            raise DataError(f"class directory {cdir} does not exist; expected {cdir}/Good/<object>/A000_I01.png "
                            f"(classes found: {', '.join(self.categories())})")
        subdirs = {e.name: e.path for e in _dirs(cdir, self.problems, "Good, NG and GT")}
        for name in sorted(set(subdirs) - {"Good", "NG", "GT"}):
            self.problems.report("stray_dir", subdirs[name], "unexpected directory; expected only Good, NG and GT")
        if "Good" not in subdirs:
            raise DataError(f"{cdir / 'Good'} does not exist; every class needs Good/<object>/ image directories")
        objects: list[_Object] = []
        good_names: list[str] = []
        for status in STATUSES:
            if status not in subdirs:
                log.warning("%s has no NG directory: the class has no anomalous test objects", cdir)
                continue
            for entry in _dirs(subdirs[status], self.problems, "object"):
                obj = _Object(category, status, entry.name)
                self._scan_object(obj, entry.path)
                objects.append(obj)
                if status == "Good" and obj.named:
                    good_names.append(entry.name)
        if self.verify == "full":
            self._decode(objects)
        self._check_views(category, objects)
        ng = {o.name: o for o in objects if o.status == "NG"}
        if "GT" in subdirs:
            for entry in _dirs(subdirs["GT"], self.problems, "object"):
                if entry.name not in ng:
                    self.problems.report("orphan_mask", entry.path, f"GT directory without NG/{entry.name}; expected"
                                         " one GT directory per NG object")
                    continue
                ng[entry.name].has_gt_dir = True
                self._scan_masks(ng[entry.name], entry.path)
        for obj in ng.values():
            if not obj.has_gt_dir:
                self.problems.report("missing_gt", cdir / "GT" / obj.name, f"NG object {obj.name} has no GT directory;"
                                     " expected one mask per view (A000_mask.png ...)")
                obj.images = {}
            elif self.require_masks:
                missing = sorted({v for v, _ in obj.images} - set(obj.masks))
                if missing:
                    self.problems.report("missing_mask", cdir / "GT" / obj.name, f"no mask for view(s) {missing}; "
                                         "expected one per view (require_masks=true)")
                    obj.images = {k: v for k, v in obj.images.items() if k[0] in obj.masks}
        return objects, good_names

    def _check_views(self, category: str, objects: list[_Object]) -> None:
        expected = set().union(*(set(o.images) for o in objects)) if objects else set()
        for obj in objects:
            missing = sorted(expected - set(obj.images) - obj.rejected)  # unusable files are reported already
            if missing and obj.images:
                shown = ", ".join(f"{v}_{i}.png" for v, i in missing[:4])
                more = f" and {len(missing) - 4} more" if len(missing) > 4 else ""
                self.problems.report("missing_views", self.root / category / obj.status / obj.name,
                                     f"missing {len(missing)} of the class's {len(expected)} images: {shown}{more}")
            elif not obj.images:
                unlisted = "" if obj.named else " (not an object: left out of the split)"
                self.problems.report("empty_object", self.root / category / obj.status / obj.name,
                                     f"object directory holds no usable images{unlisted}; expected A###_I##.png files")


def scan_m2ad(
    root: str | Path,
    categories: list[str] | None = None,
    views: list[str] | None = None,
    illuminations: list[str] | None = None,
    train_ratio: float = 0.6,
    split_seed: int = 42,
    verify: str = "header",
    require_masks: bool = False,
    on_error: str = "raise",
    illumination_split: dict[str, list[str]] | None = None,
) -> tuple[list[SampleRecord], list[SampleRecord]]:
    """(train records, test records) of an M2AD-layout root with the official split.

    ``illumination_split`` (``{"train": [...], "heldout": [...]}``, see :func:`check_illumination_split`): scan
    under the lights of both lists (instead of ``illuminations``), after checking that the set has them.
    """
    if illumination_split is not None:
        illuminations = [*illumination_split["train"], *illumination_split["heldout"]]
    problems = ProblemLog(on_error, f"M2AD reader ({root})")
    scanner = M2ADScanner(Path(root), views, illuminations, verify, require_masks, problems)
    wanted = list(categories) if categories else scanner.categories()
    if illumination_split is not None and all((scanner.root / c).is_dir() for c in wanted):  # else scan reports it
        # file names only: an unknown light is one line before anything is decoded
        named = set().union(*(_lights_named(scanner.root / category) for category in wanted))
        check_known_lights(illumination_split, named, f"{root} ({', '.join(wanted)})")
    train: list[SampleRecord] = []
    test: list[SampleRecord] = []
    no_mask: list[Path] = []  # one per NG image without a mask file for its view
    dropped: list[str] = []
    for category in wanted:
        objects, good_names = scanner.scan_category(category)
        train_names, _ = official_split(good_names, train_ratio, split_seed)
        train_set = set(train_names)
        for obj in objects:
            records = []
            for (view, light), (path, _) in sorted(obj.images.items()):
                mask_path, nonempty = obj.masks.get(view, ("", False))
                if obj.status == "NG" and not mask_path:
                    no_mask.append(scanner.root / category / "GT" / obj.name / f"{view}_mask.png")
                records.append(SampleRecord(str(path), category, f"{obj.status}/{obj.name}", view, light,
                                            int(nonempty), int(obj.status == "NG"), str(mask_path)))
            side = "train" if obj.status == "Good" and obj.name in train_set else "test"
            if obj.named and not records:
                dropped.append(f"{category}/{obj.status}/{obj.name} ({side})")
            (train if side == "train" else test).extend(records)
    problems.finish()
    if dropped:
        log.warning("M2AD reader (%s): skipped %d object(s), each dropped from its own side of the official split "
                    "(every other object keeps its side): %s", root, len(dropped), ", ".join(dropped))
    if no_mask:
        log.warning("M2AD reader (%s): %d NG image(s) in %d view(s) have no mask file, e.g. %s: labelled normal "
                    "(M2AD's rule; require_masks=true makes this an error)", root, len(no_mask), len(set(no_mask)),
                    no_mask[0])
    return train, test


def _shown(lights: list[str] | None) -> str:
    return "null" if lights is None else f"[{', '.join(lights)}]"


def check_illumination_split(
    illuminations: list[str] | None, train: list[str] | None, heldout: list[str] | None
) -> dict[str, list[str]] | None:
    """``{"train": [...], "heldout": [...]}`` from ``data.train_illuminations`` / ``data.heldout_illuminations``
    (None when neither is set); one :class:`ConfigError` line naming the keys for a split that cannot work."""
    if train is None and heldout is None:
        return None
    keys = "data.train_illuminations and data.heldout_illuminations"
    if train is None or heldout is None:
        raise ConfigError(f"{keys} go together: set both (the lights training and calibration read, the lights only "
                          f"the test adds) or neither; got {_shown(train)} and {_shown(heldout)}")
    if illuminations is not None:
        raise ConfigError(f"data.illuminations={_shown(illuminations)} cannot be set with {keys}: the test split "
                          "reads the lights of both lists; leave data.illuminations null")
    split = {"train": [str(x) for x in train], "heldout": [str(x) for x in heldout]}
    for side, lights in split.items():
        repeated = sorted({x for x in lights if lights.count(x) > 1})
        if not lights or repeated:
            what = f"lists {', '.join(repeated)} twice" if repeated else "is empty"
            raise ConfigError(f"data.{side}_illuminations={_shown(lights)} {what}; expected distinct lights, e.g. "
                              "[I01, I10]")
    shared = [x for x in split["train"] if x in split["heldout"]]
    if shared:
        raise ConfigError(f"{keys} share {', '.join(shared)}; a held-out light must not be a training light "
                          f"(got {_shown(split['train'])} and {_shown(split['heldout'])})")
    return split


def check_known_lights(split: dict[str, list[str]] | None, known: list[str] | set[str], where: str) -> None:
    """One :class:`ConfigError` line naming the key of a light ``where`` (the set) does not have."""
    for side, lights in (split or {}).items():
        unknown = [x for x in lights if x not in known]
        if unknown:
            raise ConfigError(f"data.{side}_illuminations={_shown(lights)}: {', '.join(unknown)} "
                              f"{'is' if len(unknown) == 1 else 'are'} not a light of {where} (it has "
                              f"{', '.join(sorted(known)) or 'none'})")


@register("datamodule", "m2ad")
class M2ADDataModule(RecordDataModule):
    """Any M2AD-layout root: official split, class-separated (``categories=[X]``) or unified (all).

    ``views``/``illuminations`` restrict the images used (e.g. ``[A000, A030]``, ``[I01]``);
    ``train_illuminations``/``heldout_illuminations`` (set both, or neither) are an illumination shift: the set is
    scanned under the lights of both lists, so the object split and the problems reported are the full set's; then
    training and validation (and with them pairs, pre-training, memory banks, fitted statistics and the image
    threshold) keep the training lights only, while the test split holds the test objects under both lists;
    :meth:`illumination_split` names them for the evaluation;
    ``verify``: ``header`` checks every PNG's signature, size and trailer at setup, ``full`` (the
    default) also decodes every image the split reads, so damaged pixel data is one error at setup
    instead of a worker crash mid-run (about 1.6 ms of CPU per 256x256 PNG, spread over the cores),
    ``none`` trusts the files.
    """

    def __init__(
        self,
        root: str,
        categories: list[str] | None = None,
        views: list[str] | None = None,
        illuminations: list[str] | None = None,
        train_illuminations: list[str] | None = None,
        heldout_illuminations: list[str] | None = None,
        train_ratio: float = 0.6,
        split_seed: int = 42,
        verify: str = "full",
        require_masks: bool = False,
        on_error: str = "raise",
        **loader_kwargs,
    ) -> None:
        super().__init__(**loader_kwargs)
        self.split_lights = check_illumination_split(
            list(illuminations) if illuminations is not None else None,
            list(train_illuminations) if train_illuminations is not None else None,
            list(heldout_illuminations) if heldout_illuminations is not None else None,
        )  # before the root is checked or any model is built
        self.root = str(root)
        if not self.creates_root and not Path(self.root).is_dir():  # before any model is built
            raise DataError(
                f"data.root={self.root}: no such directory; expected an M2AD-layout root "
                "<root>/<Class>/{Good,NG,GT}/<object>/A000_I01.png"
            )
        self.categories = list(categories) if categories else None
        self.views = list(views) if views else None
        self.illuminations = list(illuminations) if illuminations else None
        self.train_ratio = train_ratio
        self.split_seed = split_seed
        self.verify = verify
        self.require_masks = require_masks
        self.on_error = on_error

    #: Whether the module makes its root itself on first use (PiCo-Sim renders it); else it must exist.
    creates_root = False

    def describe(self) -> str:
        return f"M2AD reader ({self.root})"

    def illumination_split(self) -> dict[str, list[str]] | None:
        if self.split_lights is None:
            return None
        return {side: list(lights) for side, lights in self.split_lights.items()}

    def defect_types(self) -> dict[tuple[str, str], str] | None:
        """{(class, "NG/<object>"): defect type} of the NG objects, from ``<root>/manifest.json`` where the set
        has one (PiCo-Sim writes it; the real M2AD has none: None)."""
        path = Path(self.root) / "manifest.json"
        if not path.is_file():
            return None
        try:
            objects = json.loads(path.read_text())["objects"]
            return {
                # the reader names objects "<Good|NG>/<name>"
                (str(o["category"]), f"{o['status']}/{o['object']}"): str(o["defect"]["type"])
                for o in objects
                if o.get("defect")
            }
        except (ValueError, KeyError, TypeError) as err:
            raise DataError(f"{path}: cannot read defect types ({type(err).__name__}: {err}); expected "
                            "'objects' records with 'category', 'object' and 'defect.type'") from err

    def build_splits(self) -> tuple[list[SampleRecord], list[SampleRecord]]:
        """The official split; with an illumination split, under the lights of both lists (filtered by ``setup``)."""
        return scan_m2ad(self.root, self.categories, self.views, self.illuminations, self.train_ratio,
                         self.split_seed, self.verify, self.require_masks, self.on_error, self.split_lights)
