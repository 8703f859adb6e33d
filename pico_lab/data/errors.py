"""Data-set problems: one clear error naming the file, or (opted in) a logged skip with counts.

Readers report every problem they find to a :class:`ProblemLog`; at the end of a scan the log
either raises one :class:`DataError` that names the first files and what was expected there
(``on_error="raise"``, the default), or logs how many items of each kind were skipped
(``on_error="skip"``). Labels are never guessed: whatever cannot be labelled is dropped.
"""

from __future__ import annotations

import logging
from collections import Counter
from dataclasses import dataclass

log = logging.getLogger(__name__)

ON_ERROR = ("raise", "skip")


class DataError(ValueError):
    """A data set on disk does not match what the reader expects."""


@dataclass(frozen=True)
class Problem:
    kind: str
    path: str
    message: str

    def __str__(self) -> str:
        return f"{self.path}: {self.message}"


class ProblemLog:
    """Collects problems during a scan; :meth:`finish` raises or logs them."""

    def __init__(self, on_error: str, source: str) -> None:
        if on_error not in ON_ERROR:
            raise ValueError(f"on_error must be one of {ON_ERROR}, got {on_error!r}")
        self.on_error = on_error
        self.source = source
        self.problems: list[Problem] = []

    def report(self, kind: str, path, message: str) -> None:
        self.problems.append(Problem(kind, str(path), message))

    @property
    def counts(self) -> dict[str, int]:
        return dict(Counter(p.kind for p in self.problems))

    def finish(self, shown: int = 5) -> None:
        if not self.problems:
            return
        if self.on_error == "raise":
            lines = "\n  ".join(str(p) for p in self.problems[:shown])
            more = len(self.problems) - shown
            tail = f"\n  ... and {more} more problem(s)" if more > 0 else ""
            raise DataError(
                f"{self.source}: {len(self.problems)} problem(s) in the data set:\n  {lines}{tail}\n"
                "(set data.on_error=skip to skip the affected files and log a count instead)"
            )
        for kind, count in sorted(self.counts.items()):
            example = next(p for p in self.problems if p.kind == kind)
            log.warning("%s: skipped %d item(s) with problem %r, e.g. %s", self.source, count, kind, example)
