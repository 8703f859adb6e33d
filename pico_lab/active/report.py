"""The active evaluation's outputs: table, paired tests, metrics, Fig. 6 (a)/(b), per-case strips.

``active.{md,csv,tex}``: one row per environment x policy x decision rule (passive rows once: with a
single view both rules agree) — accuracy after 0..T moves with 95 % Wilson intervals, mean moves,
mean U of the deciding view per step (budget of k moves), failures, seconds per case; notes under
the table for environments that ran fewer cases than requested, or none.
``active_tests.{md,csv,tex}``: exact McNemar tests after T moves. ``active_long.csv``: the same numbers unformatted.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd

from pico_lab.active.figures import accuracy_figure, case_strip, uncertainty_figure
from pico_lab.active.loop import RULES, CaseResult
from pico_lab.active.summary import compare, percent_with_interval, policy_summary, wilson_interval
from pico_lab.reports.tables import write_table

COMPARISONS = (
    ("uncertainty_greedy", "random"),
    ("uncertainty_greedy", "coverage"),
    ("uncertainty_greedy", "passive"),
    ("oracle", "uncertainty_greedy"),
)


def _rows(
    results: dict[str, dict[str, list[CaseResult]]],
    extra: dict[str, dict[str, list[int]]],
    max_moves: int,
    rules: tuple[str, ...],
) -> list[dict]:
    rows = []
    for env, by_policy in results.items():
        for policy, cases in by_policy.items():
            for rule in rules[:1] if policy == "passive" else rules:
                row = {
                    "env": env,
                    "policy": policy,
                    "rule": "any" if policy == "passive" else rule,
                    **policy_summary(cases, rule, max_moves),
                }
                rows.append(row)
        for name, outcomes in extra.get(env, {}).items():
            n, correct = len(outcomes), int(sum(outcomes))
            low, high = wilson_interval(correct, n)
            row = {"env": env, "policy": f"passive ({name})", "rule": "any", "n": n, "failures": 0}
            for k in range(max_moves + 1):
                row.update(
                    {
                        f"acc@{k}": correct / n if n else math.nan,
                        f"acc@{k}_low": low,
                        f"acc@{k}_high": high,
                        f"U@{k}": math.nan,
                    }
                )
            row.update({"mean_moves": 0.0, "stopped_by_tau": math.nan, "failed_moves": 0, "seconds_per_case": math.nan})
            rows.append(row)
    return rows


def _formatted(rows: list[dict], max_moves: int) -> pd.DataFrame:
    table = []
    for row in rows:
        label = row["policy"] + (" (upper bound)" if row["policy"] == "oracle" else "")
        out = {"Env": row["env"], "Policy": label, "Rule": row["rule"], "n": row["n"]}
        for k in range(max_moves + 1):
            out[f"Acc@{k} % [95% CI]"] = percent_with_interval(
                row[f"acc@{k}"], row[f"acc@{k}_low"], row[f"acc@{k}_high"]
            )
        out["Moves"] = f"{row['mean_moves']:.2f}"
        for k in range(max_moves + 1):
            out[f"U@{k}"] = "–" if math.isnan(row[f"U@{k}"]) else f"{row[f'U@{k}']:.4g}"
        out["Failures"] = row["failures"]
        out["s/case"] = "–" if math.isnan(row["seconds_per_case"]) else f"{row['seconds_per_case']:.2f}"
        table.append(out)
    return pd.DataFrame(table)


def _tests(results: dict[str, dict[str, list[CaseResult]]], max_moves: int, rules: tuple[str, ...]) -> pd.DataFrame:
    rows = []
    for env, by_policy in results.items():
        for first, second in COMPARISONS:
            if first not in by_policy or second not in by_policy:
                continue
            for rule in rules:
                test = compare(by_policy[first], by_policy[second], rule, max_moves)
                rows.append(
                    {
                        "Env": env,
                        "Comparison": f"{first} vs {second}",
                        "Rule": rule,
                        "n": test["n"],
                        f"Acc first @{max_moves}": f"{100 * test['accuracy_first']:.1f}",
                        f"Acc second @{max_moves}": f"{100 * test['accuracy_second']:.1f}",
                        "Only first right": test["only_first_correct"],
                        "Only second right": test["only_second_correct"],
                        "McNemar p (exact)": f"{test['p_value']:.3g}",
                    }
                )
    return pd.DataFrame(rows)


def write_report(
    out: Path,
    results: dict[str, dict[str, list[CaseResult]]],
    extra: dict[str, dict[str, list[int]]],
    calibration: dict,
    max_moves: int,
    rule: str,
    strip_cases: int,
    caption: str = "",
    notes: list[str] | None = None,
) -> dict:
    """Write every table and figure into ``out``; returns the metrics dict (also ``metrics.json``).

    ``notes``: lines printed under the table of ``active.md`` (environments that ran fewer cases than
    requested, or none) and kept in ``metrics["notes"]``."""
    rules = (rule,) + tuple(r for r in RULES if r != rule)
    rows = _rows(results, extra, max_moves, rules)
    written = write_table(_formatted(rows, max_moves), out, "active", caption)
    if notes:
        with open(out / "active.md", "a") as handle:
            handle.write("\n" + "".join(f"- **Note** {note}\n" for note in notes))
    pd.DataFrame(rows).to_csv(out / "active_long.csv", index=False)
    tests = _tests(results, max_moves, rules)
    if not tests.empty:
        written += write_table(tests, out, "active_tests", f"Paired exact McNemar tests after {max_moves} moves")
    taus = {env: calibration["tau"] for env in results}
    written.append(uncertainty_figure(results, taus, max_moves, out / "fig6a_uncertainty.png", rule))
    written.append(accuracy_figure(results, rule, max_moves, out / "fig6b_accuracy.png", extra))
    for env, by_policy in results.items():
        for policy, cases in by_policy.items():
            for result in cases[:strip_cases]:
                path = case_strip(
                    result,
                    rule,
                    calibration["threshold"],
                    calibration["tau"],
                    out / "strips" / env / policy / f"{result.case_id}.png",
                )
                if path is not None:
                    written.append(path)
    metrics = {
        "rule": rule,
        "max_moves": max_moves,
        "tau": calibration["tau"],
        "threshold": calibration["threshold"],
        "rows": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()} for row in rows],
        "files": sorted(str(p.relative_to(out)) for p in written),
        "notes": list(notes or []),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics
