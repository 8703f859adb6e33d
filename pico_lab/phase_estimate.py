"""What a run will cost, known before it runs: a short measurement at the fit's start, one log line per phase.

At the fit's first step (after the data are set up and Stage I is pre-trained, so the model is in the state its
training steps run in) :class:`PhaseEstimate` times, on a *copy* of the model with an optimiser of its own,
:data:`WARMUP_STEPS` + :data:`TIMED_STEPS` training steps, one validation batch and one test batch, and logs

- train ≈ the remaining steps x a step's time. A model with a feature cache (the frozen encoder's output of each
  training image, :mod:`pico_lab.backbones.cache`) runs its encoder only on images it has not seen, so a step
  on new images (the first timed one) and on seen ones (the second: the warm-up's batch again) are both timed,
  and the run's count of new images follows from its samplers' order (which depends on seed and epoch alone);
- validation ≈ validation batches x a batch's time (the scores and the training objective);
- test ≈ test batches x the time of a batch of as many images as a test batch holds, on validation images (a
  batch's time per image grows with its size: the main job's PiCo at bf16 on the 2-core AVX-512 host, 43-46 ms an
  image in 16-image batches, 58-59 ms in the test's 32), plus the metrics and figures,
  :data:`METRICS_SECONDS_PER_ROW` a row each metrics block reads (:func:`evaluated_rows`).

Each batch's loading (reading and decoding its images, timed as the batch is built here) adds to its time where it
shares the compute's cores (:func:`loading_adds`): in this process, or in loader workers on a CPU with no core to
spare besides the compute's threads. On a GPU, or with spare cores, the workers load while the model computes.
The evaluator's streaming of the predictions to disk is left out (0.6 % of the test phase in a profile of the main
job, ``outputs/reference/profiles/test_phase_pyspy_summary.txt``).

The rendering of a data set made on first use is estimated by its own progress lines, from its first objects
(:class:`pico_lab.sim.dataset.RenderProgress`): they come before anything here can run.

Nothing the run computes changes: the steps run on a copy (the frozen parameters, which no step changes, are
shared rather than copied, which keeps the copy small), the batches come from loaders of their own (the run's
loaders and samplers are not touched) built with the data-loading in this process, and every random state
(torch CPU and CUDA, numpy, Python) is put back afterwards (``torch.random.fork_rng`` and
:func:`pico_lab.models.module.rng_states`). ``estimate=false`` switches it off; ``estimate=auto`` (the default)
leaves it out where the measurement's batches would be more than :data:`MAX_SHARE` of the run's (a run of a few
steps: the estimate would cost as much as the run), ``estimate=true`` measures whatever the run.
"""

from __future__ import annotations

import copy
import gc
import logging
import time
from collections.abc import Iterator
from contextlib import contextmanager

import lightning as L
import torch
from lightning.fabric.utilities.data import _set_sampler_epoch
from lightning.pytorch.utilities import move_data_to_device

from pico_lab.memory import return_freed_memory
from pico_lab.models.module import rng_states, set_rng_states
from pico_lab.provenance import PhaseClock, usable_cores

log = logging.getLogger(__name__)

#: Training steps run before timing (the first step allocates, creates the optimiser state and kernels).
WARMUP_STEPS = 1
#: Timed training steps: one on new images, one on the warm-up's images (seen: cached features where cached).
TIMED_STEPS = 2
#: Seconds per evaluated test row (:func:`evaluated_rows`) of the metrics and figures after the test loop (reading
#: the stored maps back, every metric per class and defect type, the figures). The main job: 39 s for its 4,320
#: rows (the evaluator's 25 s end the loop's last progress interval in ``outputs/reference/first_run_avx512_bf16/
#: __main__.log``, the figures take 13.5 s after it); light-shift jobs, whose blocks read 12,960 rows: 112-200 s.
#: Not a share of the loop: it does not depend on the model.
METRICS_SECONDS_PER_ROW = 0.010
#: The phases estimated, in the order of a run.
PHASES = ("train", "validation", "test")
#: ``estimate=auto`` measures only where the measurement's batches are at most this share of the run's.
MAX_SHARE = 0.1


def _duration(seconds: float) -> str:
    """``42 s``, ``4 min 16 s``, ``1 h 02 min``."""
    total = round(max(0.0, seconds))
    if total < 60:
        return f"{total} s"
    if total < 3600:
        return f"{total // 60} min {total % 60:02d} s"
    return f"{total // 3600} h {total % 3600 // 60:02d} min"


@contextmanager
def preserved_rng(device: torch.device) -> Iterator[None]:
    """Every random state (torch CPU and the device's CUDA generator, numpy, Python) as it was on entry."""
    states = rng_states()
    devices = [device] if device.type == "cuda" else []
    with torch.random.fork_rng(devices=devices):
        try:
            yield
        finally:
            set_rng_states(states)


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def _image_ids(entries) -> list[int] | None:
    """The dataset indices one batch reads: a sampler's ints, or the int parts of pair entries
    (``(anchor, partner, kind)``); ``None`` for entries of another kind."""
    ids: list[int] = []
    for entry in entries:
        if isinstance(entry, int):
            ids.append(entry)
        elif isinstance(entry, (tuple, list)):
            ids.extend(part for part in entry if isinstance(part, int))
        else:
            return None
    return ids


def _batch(loader, entries) -> tuple[dict, float]:
    """The batch a loader makes of one entry list of its batch sampler, built here (no worker processes), and the
    seconds its loading took."""
    begun = time.perf_counter()
    return loader.collate_fn([loader.dataset[entry] for entry in entries]), time.perf_counter() - begun


def _images_batch(sample, loader, images: int) -> tuple[dict, float]:
    """A batch of ``images`` of ``sample``'s images (fewer where it holds fewer; partners count as images, a paired
    loader's anchors and partners alike, in the order its batches read them), collated as ``loader`` collates, and
    the seconds its loading took."""
    base = getattr(sample.dataset, "base", sample.dataset)  # a paired data set's images
    ids: list[int] = []
    for entries in sample.batch_sampler:
        ids.extend(i for i in _image_ids(entries) or [] if i not in ids)
        if len(ids) >= images:
            break
    begun = time.perf_counter()
    return loader.collate_fn([base[i] for i in ids[:images]]), time.perf_counter() - begun


def loading_adds(loader, device: torch.device) -> bool:
    """Whether a batch's loading adds to its compute time (module docstring): loaded in this process, or by worker
    processes on a CPU without a core for each of them besides the compute's threads."""
    workers = int(getattr(loader, "num_workers", 0) or 0)
    return workers == 0 or (device.type == "cpu" and usable_cores() < torch.get_num_threads() + workers)


def _first_entries(loader, count: int) -> list[list]:
    entries = []
    for batch in loader.batch_sampler:
        entries.append(list(batch))
        if len(entries) == count:
            break
    return entries


def new_images_per_step(loader, first_step: int, steps: int, per_epoch: int) -> list[int] | None:
    """For each training batch from ``first_step`` (a resumed run starts with an empty cache) to ``first_step +
    steps``, ``per_epoch`` batches an epoch: how many of its images no earlier of these batches read. Follows the
    loader's samplers epoch by epoch as Lightning sets them; ``None`` when the entries are not dataset indices."""
    sampler = loader.batch_sampler
    if getattr(sampler, "warn_repeats", False):
        sampler.warn_repeats = False  # this loader's own sampler: the run's own tells its repeats
    if per_epoch <= 0:
        return None
    seen: set[int] = set()
    counts: list[int] = []
    epoch, step = first_step // per_epoch, (first_step // per_epoch) * per_epoch
    while len(counts) < steps:
        _set_sampler_epoch(loader, epoch)
        for index, entries in enumerate(sampler):
            if index >= per_epoch:
                break
            if step >= first_step:
                ids = _image_ids(entries)
                if ids is None:
                    return None
                counts.append(len(set(ids) - seen))
                seen.update(ids)
                if len(counts) == steps:
                    break
            step += 1
        epoch += 1
    return counts


def remaining_batches(trainer: L.Trainer) -> int | None:
    """Training batches left in this fit (``max_steps`` or ``max_epochs``, whichever stops first)."""
    accumulate = max(1, int(trainer.accumulate_grad_batches))
    limits = []
    if trainer.max_steps and trainer.max_steps > 0:
        limits.append((trainer.max_steps - trainer.global_step) * accumulate)
    per_epoch = trainer.num_training_batches
    if trainer.max_epochs and trainer.max_epochs > 0 and per_epoch not in (None, float("inf")):
        limits.append(int(trainer.max_epochs * per_epoch) - trainer.global_step * accumulate)
    return max(0, min(limits)) if limits else None


def _images_per_batch(loader, default: int) -> int:
    """Images in the first batch of ``loader``, counted from its batch sampler (no image is read): the test batch is
    timed on another loader's images (:func:`timing_loader`), whose batches hold another count of them."""
    entries = _first_entries(loader, 1)
    ids = _image_ids(entries[0]) if entries else None
    return len(ids) if ids else default


def _eval_batches(loader, limit) -> float:
    """Batches of an evaluation loader (its last, partial one counted whole: a batch's fixed costs stay)."""
    batches = len(loader.batch_sampler)
    if isinstance(limit, int):
        batches = min(batches, limit)
    elif limit is not None:
        batches *= float(limit)
    return batches


class _Copy:
    """The model, an optimiser of its own and the trainer's precision context: what one training step runs."""

    def __init__(self, trainer: L.Trainer, module: L.LightningModule) -> None:
        model = module.model
        shared = {id(p): p for p in model.parameters() if not p.requires_grad}  # frozen: no step changes them
        self.model = copy.deepcopy(model, shared)
        self.optimizer = None if model.training_free else module.optimizer_factory(self.model.trainable_parameters())
        self.clip = getattr(module, "gradient_clip_norm", None)
        self.precision = trainer.precision_plugin
        self.device = module.device
        self.step = trainer.global_step

    def train_step(self, batch: dict) -> float:
        self.model.train()
        _sync(self.device)
        begun = time.perf_counter()
        with self.precision.train_step_context():
            terms = self.model.compute_losses(batch, step=self.step)
            loss = torch.stack(list(terms.values())).sum()
        loss.backward()
        if self.clip:
            torch.nn.utils.clip_grad_norm_(self.model.trainable_parameters(), self.clip)
        self.optimizer.step()
        self.optimizer.zero_grad(set_to_none=True)
        _sync(self.device)
        return time.perf_counter() - begun

    def eval_batch(self, batch: dict, context, with_losses: bool) -> float:
        self.model.eval()
        _sync(self.device)
        begun = time.perf_counter()
        with torch.inference_mode(), context():
            self.model.predict(batch)
            if with_losses:
                self.model.validation_losses(batch, step=self.step)
        _sync(self.device)
        return time.perf_counter() - begun

    def close(self) -> None:
        release = getattr(self.model, "release_feature_cache", None)
        if release is not None:
            release()
        self.model = self.optimizer = None
        gc.collect()
        return_freed_memory()


def timing_loader(datamodule, phase: str, loader, validation):
    """The loader whose first batch times ``phase``: the test batch is timed on validation images (same shapes and
    cost), so a test image is read only in the test pass — under a light-shift split (``illumination_split``) the
    held-out lights are never read before it; without validation images such a split is not timed (``None``)."""
    if phase != "test":
        return loader
    if validation and len(validation.dataset):
        return validation
    split = getattr(datamodule, "illumination_split", None)
    return None if callable(split) and split() else loader


def evaluated_rows(datamodule, images: int) -> int:
    """Test rows the evaluator's metrics read: every image once at the top level; under a light-shift split
    (``illumination_split``) twice more, in the ``in_distribution`` + ``shifted`` blocks and in the per-light ones
    (:func:`pico_lab.evaluation.evaluate.illumination_blocks`)."""
    split = getattr(datamodule, "illumination_split", None)
    return images * (3 if callable(split) and split() else 1)


def measured_and_run_batches(trainer: L.Trainer, module: L.LightningModule) -> tuple[int, float]:
    """Batches :func:`measure` runs (the training steps, one validation and one test batch) and the batches of the
    run (training steps left, one validation pass, the test pass), counted from the loaders' samplers."""
    datamodule = trainer.datamodule
    training = 0 if module.model.training_free else remaining_batches(trainer) or 0
    measured = (WARMUP_STEPS + TIMED_STEPS if training else 0) + 2
    run = float(training)
    for loader, limit in ((datamodule.val_dataloader(), trainer.limit_val_batches),
                          (datamodule.test_dataloader(), trainer.limit_test_batches)):
        if loader and len(loader.dataset):
            run += _eval_batches(loader, limit)
    return measured, run


def measure(trainer: L.Trainer, module: L.LightningModule) -> dict:
    """``{"seconds": {phase: estimate}, "detail": {...}}`` from a few steps and batches on a copy (module docstring)."""
    datamodule = trainer.datamodule
    work = _Copy(trainer, module)
    seconds: dict[str, float] = {}
    detail: dict[str, object] = {}
    try:
        batches = remaining_batches(trainer)
        if work.optimizer is not None and batches:
            loader = datamodule.train_dataloader()
            first, second = (_first_entries(loader, 2) + [None, None])[:2]
            warm, load = _batch(loader, first)
            if second:
                fresh, load = _batch(loader, second)
            warm = move_data_to_device(warm, work.device)
            fresh = move_data_to_device(fresh, work.device) if second else warm
            load = load if loading_adds(loader, work.device) else 0.0
            warmup = sum(work.train_step(warm) for _ in range(WARMUP_STEPS))
            new_step = work.train_step(fresh)  # images the copy has not seen
            seen_step = work.train_step(warm)  # the warm-up's images again
            images = len(_image_ids(second or first) or [])
            new_in_fresh = len(set(_image_ids(second) or []) - set(_image_ids(first) or [])) if second else 0
            per_epoch = min(len(loader.batch_sampler), int(min(trainer.num_training_batches, 1e12)))
            done = trainer.global_step * max(1, int(trainer.accumulate_grad_batches))
            counts = new_images_per_step(datamodule.train_dataloader(), done, batches, per_epoch)
            per_new_image = max(0.0, new_step - seen_step) / new_in_fresh if new_in_fresh else 0.0
            if counts is None or not per_new_image:
                train = batches * (new_step + load)
            else:
                train = batches * (seen_step + load) + sum(counts) * per_new_image
            seconds["train"] = train + max(0.0, warmup - new_step)  # the run's first step costs what the warm-up did
            detail["train"] = {"batches": batches, "step_new_images_s": round(new_step, 3),
                               "step_seen_images_s": round(seen_step, 3), "images_per_step": images,
                               "new_images": sum(counts) if counts is not None else None, "load_s": round(load, 3)}
        validation = datamodule.val_dataloader()
        for phase, loader, limit, with_losses in (
            ("validation", validation, trainer.limit_val_batches,
             bool(module.model.losses) and not module.model.training_free),
            ("test", datamodule.test_dataloader(), trainer.limit_test_batches, False),
        ):
            if not loader or not len(loader.dataset):
                continue
            sample = timing_loader(datamodule, phase, loader, validation)
            if sample is None:
                continue
            context = work.precision.val_step_context if phase == "validation" else work.precision.test_step_context
            if phase == "test":  # as many images as a test batch: a batch's time per image depends on its size
                wanted = _images_per_batch(loader, 1)
                batch, load = _images_batch(sample, loader, wanted)
            else:
                batch, load = _batch(sample, _first_entries(sample, 1)[0])
            batch = move_data_to_device(batch, work.device)
            took, count = work.eval_batch(batch, context, with_losses), _eval_batches(loader, limit)
            if phase == "test" and len(batch["image"]) < wanted:  # fewer validation images than a test batch holds
                took, load = (t * wanted / len(batch["image"]) for t in (took, load))
            took += load if loading_adds(loader, work.device) else 0.0
            seconds[phase] = count * took
            if phase == "test":
                rows = evaluated_rows(datamodule, min(len(loader.dataset), count * wanted))
                seconds[phase] += METRICS_SECONDS_PER_ROW * rows
            detail[phase] = {"batches": round(count, 2), "batch_s": round(took, 3), "load_s": round(load, 3)}
    finally:
        work.close()
    return {"seconds": {k: round(v, 1) for k, v in seconds.items()}, "detail": detail}


def estimate_line(found: dict, took: float) -> str:
    seconds, detail = found["seconds"], found["detail"]
    parts = []
    if "train" in seconds:
        d = detail["train"]
        parts.append(f"train {_duration(seconds['train'])} ({d['batches']} steps, {d['step_new_images_s']:.2f} s "
                     f"on new images / {d['step_seen_images_s']:.2f} s on seen ones)")
    for phase in ("validation", "test"):
        if phase in seconds:
            d = detail[phase]
            extra = " with metrics and figures" if phase == "test" else ""
            parts.append(f"{phase} {_duration(seconds[phase])} ({d['batches']:g} batches x {d['batch_s']:.2f} s"
                         f"{extra})")
    total = sum(seconds.values())
    return (f"estimate: {'; '.join(parts) or 'nothing to estimate'}; in all {_duration(total)} "
            f"(measured in {took:.1f} s on a copy of the model)")


def comparison_line(estimate: dict[str, float], measured: dict[str, float]) -> str:
    """Each estimated phase's measured time against its estimate (``+10 %``: took 10 % longer)."""
    parts = [f"{phase} {_duration(measured[phase])} (estimate {_duration(estimate[phase])}, "
             f"{(measured[phase] / estimate[phase] - 1) * 100:+.0f} %)"
             for phase in PHASES if phase in estimate and phase in measured and estimate[phase] > 0]
    return "phases against the estimate: " + ("; ".join(parts) or "none measured")


class PhaseEstimate(L.Callback):
    """Log the estimate of each phase at the fit's first step (see the module docstring); ``seconds`` holds it.

    It comes after the run's :class:`~pico_lab.provenance.PhaseClock` in the callbacks, whose ``train`` phase it
    restarts after measuring (the estimate is a phase of its own). One process only: under DDP the other ranks
    would wait at their first step's collective meanwhile."""

    def __init__(self, clock: PhaseClock | None = None, always: bool = False) -> None:
        self.clock = clock
        self.always = always  # estimate=true: measure even a run shorter than the measurement is worth
        self.seconds: dict[str, float] | None = None

    def on_train_start(self, trainer: L.Trainer, pl_module: L.LightningModule) -> None:
        if trainer.world_size > 1:
            log.info("estimate: not measured under DDP (%d processes)", trainer.world_size)
            return
        if not self.always:
            with preserved_rng(pl_module.device):  # building loaders may draw seeds
                measured, run = measured_and_run_batches(trainer, pl_module)
            if measured > MAX_SHARE * run:
                log.info("estimate: not measured, it would run %d of this run's %g batches (estimate=true measures "
                         "anyway)", measured, run)
                return
        if self.clock is not None:
            self.clock.start("estimate")
        begun = time.perf_counter()
        try:
            with preserved_rng(pl_module.device):
                found = measure(trainer, pl_module)
        except Exception as err:  # noqa: BLE001 - an estimate never stops the run it estimates
            found = None
            log.warning("estimate: not measured (%s: %s); the run goes on", type(err).__name__, err)
        if self.clock is not None:
            self.clock.stop("estimate")
            self.clock.start("train")  # the fit's steps start now (the clock's on_train_start ran before this)
        if found is not None:
            self.seconds = found["seconds"]
            log.info("%s", estimate_line(found, time.perf_counter() - begun))
