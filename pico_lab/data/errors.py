"""Data-set problems: one clear error naming the file, or (opted in) a logged skip with counts and names.

Readers report every problem they find to a :class:`ProblemLog`; at the end of a scan the log
either raises one single-line :class:`DataError` that names the first files and what was expected
there (``on_error="raise"``, the default), or logs how many items of each kind were skipped and
their names (``on_error="skip"``). Labels are never guessed: whatever cannot be labelled is dropped.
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

    def finish(self, shown: int = 5, listed: int = 20) -> None:
        """Raise one single-line :class:`DataError` naming the first ``shown`` problems, or (skip) log each
        kind with its count and the first ``listed`` names, so a skipped file or object is findable."""
        if not self.problems:
            return
        if self.on_error == "raise":
            raise DataError(
                f"{self.source}: {len(self.problems)} problem(s) in the data set: {_join(self.problems, shown)} "
                "(set data.on_error=skip to skip the affected files and log them instead)"
            )
        for kind, count in sorted(self.counts.items()):
            of_kind = [p for p in self.problems if p.kind == kind]
            log.warning("%s: skipped %d item(s) with problem %r (%s): %s", self.source, count, kind,
                        of_kind[0].message, _join([p.path for p in of_kind], listed, ", "))


def _join(items: list, shown: int, sep: str = "; ") -> str:
    more = len(items) - shown
    return sep.join(str(i) for i in items[:shown]) + (f"{sep}... and {more} more" if more > 0 else "")
