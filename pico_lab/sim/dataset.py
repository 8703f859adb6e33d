"""Render the PiCo-Sim data set in M2AD's on-disk layout.

Layout (the same one the M2AD reader reads)::

    <root>/<Class>/Good/<object>/A000_I01.png        one image per (view, illumination)
    <root>/<Class>/NG/<object>/A000_I01.png
    <root>/<Class>/GT/<object>/A000_mask.png         one mask per view of an NG object (0/255);
                                                      empty where the view does not see the defect
    <root>/manifest.json                             seed, config, hash, per-file sha256, metadata
    <root>/config.json                               written first: which config this directory holds
    <root>/_contact_sheets/<Class>.png               views x illuminations of a normal and an NG object
    <root>/.progress/<Class>__<object>.json          per-object completion records (resume)

Determinism: every object draws from its own ``numpy`` generator seeded by (seed, class, status,
index), so objects do not depend on the order or on an interrupted earlier run; rendering and PNG
encoding are deterministic on a given machine and MuJoCo/Mesa version (same bytes twice). Resume:
an object counts as done only when its record exists (written after all its files); files are
written atomically (:mod:`pico_lab.atomic_files`).

Rendering teleports the arm to the IK solution of each view (see :mod:`pico_lab.sim.motion` for
why that equals the settled physical pose and for the physics-driven move of the active loop).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import logging
import os
import time
import zlib
from collections.abc import Callable, Collection
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from pico_lab.atomic_files import remove_stale_temp, write_json_atomic, write_png_atomic

log = logging.getLogger(__name__)

GENERATOR_VERSION = 4  # bump whenever a code change alters the rendered bytes (it is part of the hash)
M2AD_VIEWS = tuple(range(0, 360, 30))
SMALL_CATEGORIES = ("Cube", "Dice", "Ring", "Tube", "Holder", "Car")


def _defaults_of(cls) -> dict:
    return {f.name: (f.default if f.default is not dataclasses.MISSING else f.default_factory()) for f in
            dataclasses.fields(cls)}


@dataclass(frozen=True)
class SimDatasetConfig:
    """Everything that decides the rendered bytes (and so the config hash). Angles in degrees."""

    name: str = "small"
    categories: tuple[str, ...] = SMALL_CATEGORIES
    good_objects: int = 30
    ng_objects: int = 18
    views: tuple[int, ...] = (0, 60, 120, 180, 240, 300)
    illuminations: tuple[str, ...] = ("I01", "I04", "I07", "I10")
    seed: int = 0
    image_size: int = 256
    shadow_size: int = 1024
    view_tilt_deg: float = 1.5  # per-view jitter of the arm pose on top of the object's grasp tilt
    scale_jitter: float = 0.06
    color_jitter: float = 0.08
    color_variants: int | None = 1  # palette colours per material slot (None: all; see objects.py)
    grasp_yaw_deg: float = 6.0
    grasp_tilt_deg: float = 4.0
    min_mask_pixels: int = 12  # a view showing fewer defect pixels gets an empty mask
    min_visible_pixels: int = 60  # an NG object's defect must show this many pixels in its best view
    defect_retries: int = 8
    png_compression: int = 1
    gl_backend: str = "egl"
    defects: dict = field(default_factory=dict)  # overrides of pico_lab.sim.defects.DefectConfig
    cell: dict = field(default_factory=dict)  # overrides of pico_lab.sim.cell.CellConfig
    ik: dict = field(default_factory=dict)  # overrides of pico_lab.sim.ik.IKConfig

    def __post_init__(self) -> None:
        from pico_lab.sim.lights import LIGHT_RIGS
        from pico_lab.sim.objects import CATEGORIES

        problems = []
        unknown = [c for c in self.categories if c not in CATEGORIES]
        if unknown:
            problems.append(f"categories {unknown} unknown (known: {', '.join(CATEGORIES)})")
        bad_views = [v for v in self.views if v not in M2AD_VIEWS]
        if bad_views:
            problems.append(f"views {bad_views} must be M2AD turntable angles {list(M2AD_VIEWS)}")
        bad_rigs = [r for r in self.illuminations if r not in LIGHT_RIGS]
        if bad_rigs:
            problems.append(f"illuminations {bad_rigs} unknown (known: {', '.join(LIGHT_RIGS)})")
        if self.good_objects < 1 or self.ng_objects < 0:
            problems.append("good_objects must be >= 1 and ng_objects >= 0")
        for name, group in (("views", self.views), ("illuminations", self.illuminations),
                            ("categories", self.categories)):
            if len(set(group)) != len(group) or not group:
                problems.append(f"{name} must be a non-empty list without repeats, got {list(group)}")
        if problems:
            raise ValueError("data.sim: " + "; ".join(problems))

    @classmethod
    def from_dict(cls, values: dict[str, Any] | None) -> SimDatasetConfig:
        """Build from a plain (YAML) dict; unknown keys are an error that lists the known ones."""
        values = dict(values or {})
        known = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ValueError(f"data.sim: unknown key(s) {unknown}; known keys: {', '.join(sorted(known))}")
        from pico_lab.sim.cell import CellConfig
        from pico_lab.sim.defects import DefectConfig
        from pico_lab.sim.ik import IKConfig

        for key, sub in (("defects", DefectConfig), ("cell", CellConfig), ("ik", IKConfig)):
            extra = sorted(set(values.get(key) or {}) - set(_defaults_of(sub)))
            if extra:
                raise ValueError(f"data.sim.{key}: unknown key(s) {extra}; known: {', '.join(_defaults_of(sub))}")
        for key in ("categories", "views", "illuminations"):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)

    def to_dict(self) -> dict:
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def config_hash(self) -> str:
        """sha256 of the canonical JSON of the config and the generator version."""
        payload = json.dumps({"config": self.to_dict(), "generator_version": GENERATOR_VERSION}, sort_keys=True)
        return hashlib.sha256(payload.encode()).hexdigest()

    def directory_name(self) -> str:
        return f"pico_sim_{self.name}_{self.config_hash()[:10]}"

    def cell_config(self):
        from pico_lab.sim.cell import CellConfig

        values = {"image_size": self.image_size, "shadow_size": self.shadow_size, "rigs": tuple(self.illuminations)}
        values.update({k: tuple(v) if isinstance(v, list) else v for k, v in self.cell.items()})
        return CellConfig(**values)

    def defect_config(self):
        from pico_lab.sim.defects import DefectConfig

        return DefectConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in self.defects.items()})

    def ik_config(self):
        from pico_lab.sim.ik import IKConfig

        return IKConfig(**self.ik)

    def object_plan(self, category: str) -> list[tuple[str, str, int]]:
        """(object name, status, index): Good objects 000.., then NG objects numbered after them."""
        plan = [(f"{i:03d}", "Good", i) for i in range(self.good_objects)]
        plan += [(f"{self.good_objects + j:03d}", "NG", j) for j in range(self.ng_objects)]
        return plan


def object_rng(seed: int, category: str, status: str, index: int) -> np.random.Generator:
    """The object's own generator: independent of render order and of other categories."""
    key = (zlib.crc32(category.encode()), 0 if status == "Good" else 1, index)
    return np.random.default_rng(np.random.SeedSequence(entropy=seed, spawn_key=key))


def view_name(angle: int) -> str:
    return f"A{angle:03d}"


class IncompleteDataset(RuntimeError):
    """The directory holds a different config than the one asked for."""


@dataclass
class _ClassRenderer:
    """Everything that renders one category (compiled once, reused for all its objects)."""

    cell: Any
    renderer: Any
    ik: Any
    sampler: Any


def _open_category(category: str, cfg: SimDatasetConfig, gl) -> _ClassRenderer:
    from pico_lab.sim.cell import InspectionCell
    from pico_lab.sim.defects import DefectSampler
    from pico_lab.sim.ik import ArmIK
    from pico_lab.sim.objects import template
    from pico_lab.sim.render import CellRenderer

    cell = InspectionCell(template(category), cfg.cell_config())
    cell.settle_gripper()
    renderer = CellRenderer(cell, backend=cfg.gl_backend, gl_context=gl)
    return _ClassRenderer(cell, renderer, ArmIK(cell, cfg.ik_config()), DefectSampler(cell, cfg.defect_config()))


class NoVisibleDefect(RuntimeError):
    """No defect the sampler placed showed ``min_visible_pixels`` in any capture view within ``defect_retries``."""


class PlacedObject(NamedTuple):
    obj: Any
    qs: list  # the arm's joint positions of each capture view
    tilts: list[tuple[float, float]]  # each view's tilt (degrees)
    defect: Any  # None for a Good object
    masks: list[np.ndarray]  # the defect's mask per view (empty below min_mask_pixels); [] for a Good object


def place_object(cr, cfg: SimDatasetConfig, category: str, status: str, index: int, name: str) -> PlacedObject:
    """Object ``index`` of ``category``/``status`` in ``cr``'s cell (``cell``, ``renderer``, ``ik``, ``sampler``),
    with its views and, for an NG object, its defect: the draws of its own generator (:func:`object_rng`) in this
    fixed order — object, view tilts, defect tries — so a later reader (the active cell's survey) rebuilds the
    same object and defect the data set rendered."""
    from pico_lab.sim.defects import DefectPlacementError, apply_defects
    from pico_lab.sim.objects import template

    rng = object_rng(cfg.seed, category, status, index)
    obj = template(category).instance(
        rng, cfg.scale_jitter, cfg.color_jitter, cfg.grasp_yaw_deg, cfg.grasp_tilt_deg, cr.cell.cfg.texture_size,
        cfg.color_variants,
    )
    cell, renderer = cr.cell, cr.renderer
    cell.apply_object(obj)
    renderer.upload_textures()
    base_tilt = np.degrees(obj.grasp_tilt)
    tilts = [tuple(float(t) for t in base_tilt + rng.normal(0.0, cfg.view_tilt_deg, size=2)) for _ in cfg.views]
    qs = [cr.ik.solve_view(angle, tilt) for angle, tilt in zip(cfg.views, tilts)]
    if status != "NG":
        return PlacedObject(obj, qs, tilts, None, [])
    for _attempt in range(cfg.defect_retries):
        cell.set_arm_qpos(qs[0])
        try:
            defect = cr.sampler.sample(rng)
        except DefectPlacementError:
            continue
        apply_defects(cell, [defect])
        masks = []
        for q in qs:
            cell.set_arm_qpos(q)
            mask = renderer.defect_mask()
            if mask.sum() < cfg.min_mask_pixels:
                mask[:] = False
            masks.append(mask)
        if max(int(m.sum()) for m in masks) >= cfg.min_visible_pixels:
            return PlacedObject(obj, qs, tilts, defect, masks)
    raise NoVisibleDefect(
        f"{category}/NG/{name}: no visible defect after {cfg.defect_retries} tries "
        f"(min_visible_pixels={cfg.min_visible_pixels})"
    )


def _render_object(
    cr: _ClassRenderer, cfg: SimDatasetConfig, root: Path, category: str, name: str, status: str, index: int,
    pool: ThreadPoolExecutor,
) -> dict:
    from pico_lab.sim.lights import LIGHT_RIGS

    obj, qs, tilts, defect, masks = place_object(cr, cfg, category, status, index, name)
    cell, renderer = cr.cell, cr.renderer

    status_dir = root / category / status / name
    futures: dict[str, Any] = {}
    views_meta = []
    for k, (angle, q, tilt) in enumerate(zip(cfg.views, qs, tilts)):
        cell.set_arm_qpos(q)
        for rig in cfg.illuminations:
            cell.set_rig(rig)
            image = renderer.rgb()
            rel = f"{category}/{status}/{name}/{view_name(angle)}_{rig}.png"
            futures[rel] = pool.submit(write_png_atomic, status_dir / f"{view_name(angle)}_{rig}.png", image,
                                       cfg.png_compression)
        meta = {"view": view_name(angle), "angle_deg": angle, "tilt_deg": [round(t, 4) for t in tilt],
                "arm_q": [round(float(v), 6) for v in q]}
        if status == "NG":
            rel = f"{category}/GT/{name}/{view_name(angle)}_mask.png"
            mask_image = masks[k].astype(np.uint8) * 255
            futures[rel] = pool.submit(write_png_atomic, root / rel, mask_image, cfg.png_compression)
            meta["mask_pixels"] = int(masks[k].sum())
        views_meta.append(meta)
    files = {rel: future.result() for rel, future in futures.items()}
    return {
        "category": category,
        "object": name,
        "status": status,
        "index": index,
        "object_anomaly": int(status == "NG"),
        "instance": obj.metadata(),
        "defect": defect.metadata() if defect is not None else None,
        "views": views_meta,
        "illuminations": {rig: LIGHT_RIGS[rig].description for rig in cfg.illuminations},
        "files": files,
    }


def _progress_path(root: Path, category: str, name: str) -> Path:
    return root / ".progress" / f"{category}__{name}.json"


def _render_categories(cfg: SimDatasetConfig, root: Path, categories: list[str],
                       on_object: Callable[[dict], None] | None = None,
                       only: Collection[tuple[str, str]] | None = None) -> int:
    """Render the unfinished objects of ``categories`` (of those, only the ``(category, object)`` pairs in ``only``
    when given) into ``root``; returns how many were rendered."""
    from pico_lab.sim.render import make_gl_context

    todo_by_category = {
        c: [p for p in cfg.object_plan(c) if not _progress_path(root, c, p[0]).exists()
            and (only is None or (c, p[0]) in only)] for c in categories
    }
    if not any(todo_by_category.values()):
        return 0
    gl = make_gl_context(cfg.gl_backend, cfg.image_size, cfg.image_size)
    rendered = 0
    try:
        with ThreadPoolExecutor(max_workers=2) as pool:
            for category, todo in todo_by_category.items():
                if not todo:
                    continue
                cr = _open_category(category, cfg, gl)
                try:
                    for name, status, index in todo:
                        record = _render_object(cr, cfg, root, category, name, status, index, pool)
                        write_json_atomic(_progress_path(root, category, name), record)
                        rendered += 1
                        if on_object is not None:
                            on_object(record)
                finally:
                    cr.renderer.close()
    finally:
        gl.free()
    return rendered


def _die_with_parent(parent: int) -> None:
    """Have Linux SIGKILL this render process when ``parent`` dies.

    A parent killed with SIGKILL (or by the OOM killer) cannot stop its workers, which then kept rendering
    as orphans beside the next run's. The request is checked against the parent pid afterwards: a parent
    that died before it took effect would never trigger it. (Linux sends the signal when the parent *thread*
    ends; :func:`_render_parallel` waits for its workers in the thread that started them.)
    """
    import ctypes
    import os
    import signal
    import sys

    if sys.platform.startswith("linux"):
        pr_set_pdeathsig = 1  # <linux/prctl.h>
        ctypes.CDLL(None, use_errno=True).prctl(pr_set_pdeathsig, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent:
        os._exit(1)


def _worker_main() -> None:
    """``python -c`` entry of a render process: argv = config JSON, root, objects (comma-separated
    ``<category>/<object>``), parent pid."""
    import sys

    _die_with_parent(int(sys.argv[4]))
    os.environ.setdefault("LP_NUM_THREADS", "1")  # one llvmpipe thread: the processes are the parallelism
    config, root = sys.argv[1], sys.argv[2]
    objects = [tuple(item.split("/", 1)) for item in sys.argv[3].split(",")]
    categories = list(dict.fromkeys(category for category, _ in objects))
    _render_categories(SimDatasetConfig.from_dict(json.loads(config)), Path(root), categories, only=set(objects))


def _exit_on_sigterm(signum: int, frame) -> None:
    """SIGTERM as ``SystemExit``, so the ``finally`` that stops the render processes runs (the default action
    ends the parent at once and leaves them running); the message is the one line the process ends with."""
    raise SystemExit("error: rendering stopped by SIGTERM, its workers too; a rerun goes on from the finished objects")


#: A render process's Python entry (``python -X faulthandler -c``: a crash prints the Python stack to stderr).
WORKER_CODE = "from pico_lab.sim.dataset import _worker_main; _worker_main()"
#: How often a render process killed by a signal is restarted on its unfinished objects before the render fails.
CRASH_RESTARTS = 2


def _render_parallel(cfg: SimDatasetConfig, root: Path, todo: list[tuple[str, str]], processes: int,
                     on_object: Callable[[dict], None] | None) -> int:
    """The unfinished objects ``todo`` (``(category, object)``, in plan order) split into ``processes`` contiguous
    runs, one per child process (so a process opens one or two categories, and more processes than categories
    still share the work); progress records are polled for ``on_object``. Every object draws from its own
    generator and a category's renderer carries nothing from one object to the next (what resuming mid-category
    relies on too), so the bytes do not depend on the split.

    Children are plain ``python -c`` processes (not multiprocessing), so callers need no
    ``if __name__ == "__main__"`` guard. They die with this process: killed, it takes them along
    (:func:`_die_with_parent`); interrupted (Ctrl-C, SIGTERM), it kills them before it exits. They run in
    their own process group, so a Ctrl-C reaches only this process (not one traceback per worker).

    A child killed by a signal (the GL stack has segfaulted mid-render on some hosts, at no fixed object) is
    restarted on its run's unfinished objects, up to :data:`CRASH_RESTARTS` times, with a warning; the images
    are the same, since each object draws from its own generator. A child that exits with an error is not
    restarted: a Python error repeats.
    """
    import signal
    import subprocess
    import sys
    import threading

    chunks = [todo[k * len(todo) // processes : (k + 1) * len(todo) // processes] for k in range(processes)]
    chunks = [c for c in chunks if c]
    seen = {p.name for p in (root / ".progress").glob("*.json")}
    before = len(seen)

    def report_new() -> None:
        for path in sorted((root / ".progress").glob("*.json")):
            if path.name not in seen:
                seen.add(path.name)
                if on_object is not None:
                    on_object(json.loads(path.read_text()))

    def unfinished(chunk: list[tuple[str, str]]) -> list[tuple[str, str]]:
        return [(c, o) for c, o in chunk if not _progress_path(root, c, o).exists()]

    def start(chunk: list[tuple[str, str]]) -> subprocess.Popen:
        args = [json.dumps(cfg.to_dict()), str(root), ",".join(f"{c}/{o}" for c, o in chunk), str(os.getpid())]
        return subprocess.Popen([sys.executable, "-X", "faulthandler", "-c", WORKER_CODE, *args], process_group=0)

    main_thread = threading.current_thread() is threading.main_thread()  # signal handlers: main thread only
    previous = signal.signal(signal.SIGTERM, _exit_on_sigterm) if main_thread else None
    children: list[subprocess.Popen] = []
    restarts = [0] * len(chunks)
    try:
        children = [start(chunk) for chunk in chunks]
        while True:
            time.sleep(0.5)
            report_new()
            for k, child in enumerate(children):
                if child.poll() is None or child.returncode >= 0 or restarts[k] == CRASH_RESTARTS:
                    continue
                if left := unfinished(chunks[k]):
                    restarts[k] += 1
                    log.warning("a render process was killed by %s at %s/%s; restarting it on its %d unfinished "
                                "objects (%d of %d restarts)", _signal_name(-child.returncode), *left[0],
                                len(left), restarts[k], CRASH_RESTARTS)
                    children[k] = start(left)
            if all(child.poll() is not None for child in children):
                break
    finally:
        for child in children:
            if child.poll() is None:
                child.kill()
                child.wait()
        if main_thread:
            signal.signal(signal.SIGTERM, signal.SIG_DFL if previous is None else previous)
    report_new()
    # a process killed after its last object is harmless; one that exited with an error is not
    failed = [(chunk, child.returncode) for chunk, child in zip(chunks, children)
              if child.returncode > 0 or (child.returncode < 0 and unfinished(chunk))]
    if failed:
        where = [("/".join((unfinished(chunk) or chunk[-1:])[0]), code) for chunk, code in failed]
        raise RuntimeError(f"PiCo-Sim render process(es) failed at {where} (object, exit code; a negative code is "
                           f"the signal that killed it, after {CRASH_RESTARTS} restarts); see their stderr; a rerun "
                           "goes on from the finished objects")
    return len(seen) - before


def _signal_name(number: int) -> str:
    import signal

    try:
        return signal.Signals(number).name
    except ValueError:
        return f"signal {number}"


def render_processes(value: int | str) -> int:
    """``data.render_processes``: ``auto`` = the cores this process may run on (``os.sched_getaffinity``, else
    ``os.cpu_count()``), or a positive int (also as a string, as a command-line override gives it)."""
    if value == "auto":
        return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    try:
        processes = int(value) if not isinstance(value, bool | float) else 0
    except (TypeError, ValueError):
        processes = 0
    if processes < 1:
        from pico_lab.errors import ConfigError

        raise ConfigError(f"data.render_processes={value!r}: expected auto (one per core) or a positive integer")
    return processes


def generate(
    cfg: SimDatasetConfig, root: Path, on_object: Callable[[dict], None] | None = None, processes: int | str = 1
) -> dict:
    """Render (or finish rendering) the set into ``root``; returns the manifest. Idempotent.

    ``processes`` (:func:`render_processes`: ``auto`` or an int) > 1 renders the unfinished objects in that many
    parallel processes (at most one per object); the bytes are the same either way.
    """
    processes = render_processes(processes)
    root = Path(root)
    manifest_path = root / "manifest.json"
    config_path = root / "config.json"
    wanted = {"config": cfg.to_dict(), "config_hash": cfg.config_hash(), "generator_version": GENERATOR_VERSION}
    if config_path.exists():
        held = json.loads(config_path.read_text())
        if held.get("config_hash") != wanted["config_hash"]:
            raise IncompleteDataset(
                f"{root} holds PiCo-Sim config {held.get('config_hash', '?')[:10]}, not {wanted['config_hash'][:10]}; "
                "use another directory or delete this one"
            )
        if manifest_path.exists():
            return json.loads(manifest_path.read_text())
    root.mkdir(parents=True, exist_ok=True)
    write_json_atomic(config_path, wanted)
    stale = remove_stale_temp(root)
    if stale:
        log.info("removed %d half-written files from an interrupted run", stale)
    (root / ".progress").mkdir(exist_ok=True)

    from pico_lab.sim.contact_sheet import write_contact_sheet

    start = time.perf_counter()
    todo = [(c, p[0]) for c in cfg.categories for p in cfg.object_plan(c) if not _progress_path(root, c, p[0]).exists()]
    processes = max(1, min(processes, len(todo)))
    if processes == 1:
        rendered = _render_categories(cfg, root, list(cfg.categories), on_object)
    else:
        log.info("rendering %d objects in %d processes", len(todo), processes)
        rendered = _render_parallel(cfg, root, todo, processes, on_object)
    records: list[dict] = []
    for category in cfg.categories:
        category_records = [json.loads(_progress_path(root, category, p[0]).read_text())
                            for p in cfg.object_plan(category)]
        records += category_records
        write_contact_sheet(root, category, category_records, cfg)
    seconds = time.perf_counter() - start
    files = {rel: sha for r in records for rel, sha in r["files"].items()}
    manifest = dict(wanted)
    manifest.update(
        {
            "format": "M2AD",
            "seed": cfg.seed,
            "categories": {c: {"Good": cfg.good_objects, "NG": cfg.ng_objects} for c in cfg.categories},
            "views": [view_name(v) for v in cfg.views],
            "illuminations": list(cfg.illuminations),
            "objects": [{k: v for k, v in r.items() if k != "files"} for r in records],
            "files": dict(sorted(files.items())),
            "num_images": sum(1 for rel in files if "/GT/" not in rel),
            "render_seconds_last_run": round(seconds, 2),
            "objects_rendered_last_run": rendered,
            "software": _software_versions(),
        }
    )
    write_json_atomic(manifest_path, manifest)
    return manifest


def _software_versions() -> dict:
    import cv2
    import mujoco

    return {"mujoco": mujoco.__version__, "opencv": cv2.__version__, "numpy": np.__version__}


def ensure_dataset(cfg: SimDatasetConfig, data_dir: Path, processes: int | str = 1) -> Path:
    """The set's directory under ``data_dir``, rendering (or finishing) it first if needed (``processes``: see
    :func:`generate`)."""
    processes = render_processes(processes)  # a bad value is refused even when the set is cached
    root = Path(data_dir) / cfg.directory_name()
    manifest = root / "manifest.json"
    if manifest.exists():
        held = json.loads(manifest.read_text())
        if held.get("config_hash") == cfg.config_hash():
            return root
    log.info("rendering PiCo-Sim %r into %s (cached there for later runs)", cfg.name, root)
    generate(cfg, root, on_object=RenderProgress(cfg, root), processes=processes)
    return root


class RenderProgress:
    """``on_object`` callback: a log line about every 5 % of the objects (done / total, objects/s, ETA)."""

    def __init__(self, cfg: SimDatasetConfig, root: Path) -> None:
        plan = [(c, p[0]) for c in cfg.categories for p in cfg.object_plan(c)]
        self.total = len(plan)
        self.done = sum(_progress_path(root, c, name).exists() for c, name in plan)
        self.start, self.start_done = time.perf_counter(), self.done
        self.every = max(1, self.total // 20)
        if self.done:
            log.info("rendering: %d of %d objects already done (an interrupted run goes on)", self.done, self.total)

    def __call__(self, record: dict) -> None:
        self.done += 1
        if self.done % self.every and self.done != self.total:
            return
        rate = (self.done - self.start_done) / max(time.perf_counter() - self.start, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("nan")
        log.info("rendering: %d/%d objects, %.2f objects/s, ETA %d s", self.done, self.total, rate, left)
