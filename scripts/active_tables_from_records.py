"""Rebuild an active run's ``active_kinds.*``, ``active_tests.*`` and ``active_views.*`` from its per-case records
(the views table also needs ``trained_poses`` of the run's ``metrics.json``; runs before it have none).

    python scripts/active_tables_from_records.py RUN_DIR [OUT_DIR]

RUN_DIR holds ``results.jsonl`` or ``results.jsonl.gz`` (committed reference runs keep the gzipped form);
the tables go to OUT_DIR (default: RUN_DIR). The main table (``active.*``) is not rebuilt: its passive rows of
other models come from their scores, which the records do not hold.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

from pico_lab.active.records import read_results
from pico_lab.reports.active_report import write_case_tables


def main(argv: list[str]) -> int:
    if len(argv) not in (1, 2):
        print(__doc__.strip().splitlines()[2].strip(), file=sys.stderr)
        return 2
    run = Path(argv[0])
    out = Path(argv[1]) if len(argv) == 2 else run
    results = read_results(run)
    max_moves = max(len(r.decisions) for cases in results.values() for rs in cases.values() for r in rs) - 1
    metrics = run / "metrics.json"
    trained = json.loads(metrics.read_text()).get("trained_poses") if metrics.is_file() else None
    _, _, written = write_case_tables(out, results, max_moves, trained)
    print("\n".join(str(path) for path in written))
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
