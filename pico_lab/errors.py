"""One-line messages for errors a user causes in a config (typos, wrong types), with suggestions."""

from __future__ import annotations

import difflib
import errno
import inspect
import logging
import os
import re
import shutil
from pathlib import Path

from hydra.errors import InstantiationException
from hydra.utils import get_object


class ConfigError(ValueError):
    """A config value that cannot work; raised before a run writes anything."""


class CheckpointError(ValueError):
    """A checkpoint that is missing, unreadable or does not match what it is used for."""


def _free_space(path: str | os.PathLike) -> str:
    """Free space on the file system of ``path`` (or of its nearest existing parent), e.g. ``"0 B"``."""
    probe = Path(path).absolute()
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    try:
        free = float(shutil.disk_usage(probe).free)
    except OSError:
        return "unknown space"
    for unit in ("B", "KiB", "MiB", "GiB"):
        if free < 1024:
            return f"{free:.0f} {unit}" if unit == "B" else f"{free:.1f} {unit}"
        free /= 1024
    return f"{free:.1f} TiB"


class StorageError(OSError):
    """A file a run writes could not be written (disk full, quota, read-only, I/O error)."""

    @classmethod
    def of(cls, path: str | os.PathLike, err: BaseException) -> StorageError:
        """The one-line error for a failed write of ``path``: the file, why, and the space left there.

        It is logged here because the command line ends a user error with a line on stderr only, and the
        run log (``__main__.log``) should still say why the run stopped.
        """
        if isinstance(err, StorageError):
            return err
        cause = err
        while cause is not None and not isinstance(cause, OSError):  # torch's writer hides the OSError
            cause = cause.__cause__ or cause.__context__
        reason = (cause.strerror or str(cause)) if cause is not None else " ".join(str(err).split())
        message = f"cannot write {path}: {reason} ({_free_space(path)} free on its file system)"
        if cause is not None and cause.errno in (errno.ENOSPC, errno.EDQUOT):
            message += "; free space there or write the run elsewhere (hydra.run.dir / paths.root_dir)"
        logging.getLogger("pico_lab").error(message)
        return cls(message)


_UNEXPECTED = re.compile(r"unexpected keyword argument '([^']+)'")
_TARGET = re.compile(r"Error in call to target '([^']+)'")
_KEY = re.compile(r"full_key: (\S+)")


def did_you_mean(word: str, options) -> str:
    """`` (did you mean 'x'?)`` for the closest of ``options``, or ``""``."""
    close = difflib.get_close_matches(word, list(options), n=1, cutoff=0.6)
    return f" (did you mean {close[0]!r}?)" if close else ""


_SIMPLE = {"int": int, "float": (int, float), "bool": bool, "str": str}


def mistyped_argument(node, target: str, key: str) -> str | None:
    """``key.arg='abc' is a str; Target expects int`` for the first plain-typed argument given a wrong type."""
    try:
        parameters = inspect.signature(get_object(target)).parameters
    except (ValueError, TypeError, ImportError, AttributeError):
        return None
    if not isinstance(node, dict):
        return None
    for name, value in node.items():
        parameter = parameters.get(name)
        annotation = getattr(parameter, "annotation", None)
        kind = annotation if isinstance(annotation, str) else getattr(annotation, "__name__", None)
        wanted = _SIMPLE.get(kind or "")
        if wanted is None or value is None:
            continue
        if not isinstance(value, wanted) or (kind != "bool" and isinstance(value, bool)):
            return f"{key}.{name}={value!r} is a {type(value).__name__}; {target.rsplit('.', 1)[-1]} expects {kind}"
    return None


def instantiation_message(err: InstantiationException, cfg=None) -> str:
    """Hydra's "Error in call to target ..." as one line naming the config key: a keyword suggestion for an
    unknown argument, the key and expected type for a mistyped one (``cfg``: the run's config)."""
    text = str(err)
    cause = err.__cause__
    target = _TARGET.search(text)
    key = _KEY.search(text)
    where = f"{key.group(1)}" if key else (target.group(1) if target else "a config node")
    detail = f"{type(cause).__name__}: {cause}" if cause is not None else text.splitlines()[0]
    unexpected = _UNEXPECTED.search(str(cause or text))
    if unexpected and target:
        try:
            parameters = inspect.signature(get_object(target.group(1))).parameters
        except (ValueError, TypeError, ImportError, AttributeError):
            parameters = {}
        hint = did_you_mean(unexpected.group(1), parameters)
        detail = f"{where}.{unexpected.group(1)} is not an argument of {target.group(1)}{hint}"
        return detail
    if cfg is not None and key and target:
        from omegaconf import OmegaConf

        node = OmegaConf.select(cfg, key.group(1))
        typed = mistyped_argument(OmegaConf.to_container(node, resolve=False) if node is not None else None,
                                  target.group(1), key.group(1))
        if typed:
            return typed
    return f"cannot build {where} ({target.group(1) if target else '?'}): {' '.join(detail.split())}"


def override_hints(overrides: list[str]) -> list[str]:
    """After Hydra refused the command line: a did-you-mean line per unknown group option or config key."""
    from pico_lab.configs import compose_config, group_options

    hints, plain = [], []
    for override in overrides:
        if "=" not in override or override.startswith(("hydra.", "-")):
            continue
        key, value = override.split("=", 1)
        group = key.lstrip("+~").split("@")[0]
        options = group_options(group) if "." not in group else []
        if options:
            if value not in options and "," not in value:
                hints.append(f"hint: {key}={value}: no such option{did_you_mean(value, options)}; "
                             f"options: {', '.join(options)}")
        elif not key.startswith(("+", "~")):
            plain.append((key, override))
    if plain:
        try:
            cfg = compose_config([o for o in overrides if o not in {p for _, p in plain}])
        except Exception:  # noqa: BLE001 - the hints are best effort; Hydra's own message stands
            return hints
        from omegaconf import OmegaConf

        for key, _ in plain:  # the first segment that is not a key of its parent (trainr.max_epochs: trainr)
            parts, node = key.split("."), cfg
            for depth, part in enumerate(parts):
                if not OmegaConf.is_dict(node):
                    break
                if part not in node:
                    missing, parent = ".".join(parts[: depth + 1]), ".".join(parts[:depth])
                    hints.append(f"hint: {missing} is not a key of {parent or 'the config'}"
                                 f"{did_you_mean(part, [str(k) for k in node.keys()])}")
                    break
                node = node[part]
    return hints
