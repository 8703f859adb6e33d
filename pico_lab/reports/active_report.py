"""The active evaluation's outputs: table, per-kind table, paired tests, metrics, Fig. 6 (a)/(b), strips.

``active.{md,csv,tex}``: one row per environment x policy — its protocol and uncertainty, accuracy after
0..T moves with 95 % Wilson intervals, mean moves, mean U of the deciding view per step, failures, seconds
per case; passive rows of other models (their threshold fixed the same way, on the calibration cases'
starting views); notes under the table for environments that ran fewer cases than requested, or none.
``active_kinds.{md,csv,tex}``: accuracy after 0 and T moves per hard-case kind. ``active_views.*``: accuracy after
T moves by the deciding view, a capture view of the data set or a view between them that no training image shows.
``active_tests.{md,csv,tex}``: exact McNemar tests after T moves. ``active_long.csv``: the numbers unformatted.
With a pre-scan (:mod:`pico_lab.active.ceiling`): ``active_ceiling.{md,csv,tex}`` — per environment x policy
after T moves accuracy, TPR, TNR, found / findable (efficiency), true negatives / clearable, the false-positive
rate on the test's nuisance normals beside the calibration rate, pre-scan violations and the McNemar p-values
against passive, random and coverage; ``active_ceiling_kinds.*`` and ``active_defect_types.*`` the same per
hard-case kind and per defect type; ``metrics.json`` ``ceiling`` every budget, and ``invalid`` when too many
defective cases have a visited view above their pre-scan maximum (also a loud log line).
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Mapping
from pathlib import Path

import pandas as pd

from pico_lab.active.ceiling import CeilingSettings, EnvCeiling, GroupCeiling, Outcomes, ceilings
from pico_lab.active.loop import CaseResult
from pico_lab.active.poses import Pose
from pico_lab.active.prescan import CasePrescan
from pico_lab.metrics.closed_loop import compare, percent_with_interval, policy_summary, wilson_interval
from pico_lab.reports.active_figures import accuracy_figure, case_strip, uncertainty_figure
from pico_lab.reports.tables import write_table

log = logging.getLogger(__name__)

COMPARISONS = (
    ("evidence_seeking", "passive"),
    ("evidence_seeking", "random"),
    ("evidence_seeking", "coverage"),
    ("paper", "passive"),
    ("paper_map", "paper"),
    ("oracle", "evidence_seeking"),
)


def _rows(
    results: dict[str, dict[str, list[CaseResult]]],
    extra: dict[str, dict[str, list[int]]],
    max_moves: int,
) -> list[dict]:
    rows = []
    for env, by_policy in results.items():
        for policy, cases in by_policy.items():
            first = cases[0] if cases else None
            rows.append(
                {
                    "env": env,
                    "policy": policy,
                    "protocol": first.protocol if first else "",
                    "uncertainty": first.uncertainty_kind if first else "",
                    **policy_summary(cases, max_moves),
                }
            )
        for name, outcomes in extra.get(env, {}).items():
            n, correct = len(outcomes), int(sum(outcomes))
            low, high = wilson_interval(correct, n)
            row = {"env": env, "policy": f"passive ({name})", "protocol": "evidence", "uncertainty": "", "n": n,
                   "failures": 0}
            for k in range(max_moves + 1):
                row.update({f"acc@{k}": correct / n if n else math.nan, f"acc@{k}_low": low, f"acc@{k}_high": high,
                            f"U@{k}": math.nan})
            row.update({"mean_moves": 0.0, "stops": {}, "failed_moves": 0, "seconds_per_case": math.nan})
            rows.append(row)
    return rows


def _formatted(rows: list[dict], max_moves: int) -> pd.DataFrame:
    table = []
    for row in rows:
        label = row["policy"] + (" (upper bound)" if row["policy"] == "oracle" else "")
        out = {"Env": row["env"], "Policy": label, "Protocol": row["protocol"], "U": row["uncertainty"], "n": row["n"]}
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


def _kind_rows(results: dict[str, dict[str, list[CaseResult]]], max_moves: int) -> pd.DataFrame:
    rows = []
    for env, by_policy in results.items():
        for policy, cases in by_policy.items():
            for kind in sorted({r.kind for r in cases}):
                summary = policy_summary([r for r in cases if r.kind == kind], max_moves)
                row = {"Env": env, "Policy": policy, "Kind": kind, "n": summary["n"]}
                for k in (0, max_moves):
                    row[f"Acc@{k} % [95% CI]"] = percent_with_interval(
                        summary[f"acc@{k}"], summary[f"acc@{k}_low"], summary[f"acc@{k}_high"]
                    )
                row["Moves"] = f"{summary['mean_moves']:.2f}"
                rows.append(row)
    return pd.DataFrame(rows)


def _view_rows(
    results: dict[str, dict[str, list[CaseResult]]], trained_poses: Mapping[str, Mapping[str, bool]], max_moves: int
) -> pd.DataFrame:
    """Accuracy after ``max_moves`` split by the deciding view: a capture view of the data set (training images show
    it) or a view between them (no training image does). ``trained_poses``: env -> pose key -> trained."""
    rows = []
    for env, by_policy in results.items():
        trained = trained_poses.get(env)
        if not trained:
            continue
        for policy, cases in by_policy.items():
            groups: dict[str, list[int]] = {"capture view": [], "in-between view": []}
            for result in cases:
                if len(result.decided_at) <= max_moves or not result.steps:
                    continue
                pose = Pose.from_dict(result.steps[result.decided_at[max_moves]].pose)
                group = "capture view" if trained.get(pose.key, True) else "in-between view"
                groups[group].append(result.correct()[max_moves])
            for group, correct in groups.items():
                n, right = len(correct), int(sum(correct))
                low, high = wilson_interval(right, n)
                rows.append({"Env": env, "Policy": policy, "Deciding view": group, "n": n,
                             f"Acc@{max_moves} % [95% CI]": percent_with_interval(right / n if n else math.nan, low,
                                                                                 high)})
    return pd.DataFrame(rows)


def _tests(results: dict[str, dict[str, list[CaseResult]]], max_moves: int) -> pd.DataFrame:
    rows = []
    for env, by_policy in results.items():
        for first, second in COMPARISONS:
            if first not in by_policy or second not in by_policy:
                continue
            test = compare(by_policy[first], by_policy[second], max_moves)
            rows.append(
                {
                    "Env": env,
                    "Comparison": f"{first} vs {second}",
                    "n": test["n"],
                    f"Acc first @{max_moves}": f"{100 * test['accuracy_first']:.1f}",
                    f"Acc second @{max_moves}": f"{100 * test['accuracy_second']:.1f}",
                    "Only first right": test["only_first_correct"],
                    "Only second right": test["only_second_correct"],
                    "McNemar p (exact)": f"{test['p_value']:.3g}",
                }
            )
    return pd.DataFrame(rows)


def write_case_tables(
    out: Path,
    results: dict[str, dict[str, list[CaseResult]]],
    max_moves: int,
    trained_poses: Mapping[str, Mapping[str, bool]] | None = None,
) -> tuple[pd.DataFrame, pd.DataFrame, list[Path]]:
    """``active_kinds.*``, ``active_tests.*`` and (with ``trained_poses``, metrics.json's) ``active_views.*``: what the
    per-case records determine (so they can be rebuilt from a run's ``results.jsonl``,
    :func:`pico_lab.active.records.read_results`). Returns the kinds and views tables and the files written."""
    written: list[Path] = []
    kinds = _kind_rows(results, max_moves)
    if not kinds.empty:
        written += write_table(kinds, out, "active_kinds", f"Accuracy per hard-case kind after 0 and {max_moves} moves")
    views = _view_rows(results, trained_poses or {}, max_moves)
    if not views.empty:
        written += write_table(views, out, "active_views", f"Accuracy after {max_moves} moves by the deciding view: a "
                               "capture view of the data set or one between them that no training image shows")
    tests = _tests(results, max_moves)
    if not tests.empty:
        written += write_table(tests, out, "active_tests", f"Paired exact McNemar tests after {max_moves} moves")
    return kinds, views, written


def _pct(value: float | None) -> str:
    return "–" if value is None or (isinstance(value, float) and math.isnan(value)) else f"{100 * value:.1f}"


def _ratio(part: int | None, whole: int | None) -> str:
    return "–" if part is None or whole is None else f"{part} / {whole}"


def _p(value: float | None) -> str:
    return "–" if value is None else f"{value:.3g}"


def _outcome_columns(o: Outcomes, max_moves: int) -> dict:
    return {
        "n": o.n,
        f"Acc@{max_moves} %": _pct(o.accuracy),
        "TPR %": _pct(o.tpr),
        "TNR %": _pct(o.tnr),
        "Found / findable": _ratio(o.found, o.findable),
        "Efficiency %": _pct(o.efficiency),
        "TN / clearable": _ratio(o.cleared, o.clearable),
        "TN / clearable %": _pct(o.clear_efficiency),
    }


def _ceiling_rows(found: Mapping[str, EnvCeiling], max_moves: int, compare_with) -> pd.DataFrame:
    rows = []
    for env, ceiling in found.items():
        for name, policy in ceiling.policies.items():
            last = policy.at(max_moves)
            rows.append({
                "Env": env,
                "Policy": name + (" (upper bound)" if policy.upper_bound else ""),
                "Protocol": policy.protocol,
                **_outcome_columns(last, max_moves),
                "FPR nuisance % (calibration %)": f"{_pct(last.fpr_nuisance)} ({_pct(last.fpr_calibration)})",
                "Violations": len(policy.violations),
                **{f"McNemar p vs {other}": _p(policy.mcnemar_p.get(other)) for other in compare_with},
            })
    return pd.DataFrame(rows)


def _group_rows(groups: list[GroupCeiling], max_moves: int, label: str) -> pd.DataFrame:
    rows = [{"Env": g.env, "Policy": g.policy, label: g.group, **_outcome_columns(g.budgets[max_moves], max_moves)}
            for g in groups]
    return pd.DataFrame(rows)


def write_ceiling_tables(
    out: Path,
    results: dict[str, dict[str, list[CaseResult]]],
    calibrations: Mapping[str, Mapping],
    prescans: Mapping[str, Mapping[str, CasePrescan]] | None,
    max_moves: int,
    settings: CeilingSettings | None = None,
) -> tuple[dict[str, EnvCeiling], list[Path]]:
    """``active_ceiling.*``, ``active_ceiling_kinds.*`` and ``active_defect_types.*`` from the per-case records,
    the calibration thresholds and the pre-scans (None or empty: the pre-scan columns show –); returns the
    ceiling per environment and the files written. Logs every environment whose violations invalidate the run."""
    settings = settings or CeilingSettings()
    found = ceilings(results, calibrations, prescans, max_moves, settings)
    written: list[Path] = []
    table = _ceiling_rows(found, max_moves, settings.compare_with)
    if not table.empty:
        written += write_table(table, out, "active_ceiling",
                               f"What each policy found of what it could find after {max_moves} moves (pre-scan "
                               "ceiling), with exact McNemar p-values")
    kinds = _group_rows([g for c in found.values() for g in c.per_kind], max_moves, "Kind")
    if not kinds.empty:
        written += write_table(kinds, out, "active_ceiling_kinds", f"Per hard-case kind after {max_moves} moves")
    types = _group_rows([g for c in found.values() for g in c.per_defect_type], max_moves, "Defect type")
    if not types.empty:
        written += write_table(types, out, "active_defect_types", f"Per defect type after {max_moves} moves")
    for env, ceiling in found.items():
        if ceiling.invalid:
            message = (
                f"INVALID RUN: {env}: {ceiling.defective_with_violation} of {ceiling.defective} defective cases "
                f"({100 * ceiling.violation_rate:.1f} %) have a visited view scoring above their pre-scan maximum "
                f"(more than {100 * ceiling.max_violation_rate:g} %): the pre-scan is no upper bound there "
                f"(metrics.json ceiling.{env}.violations)"
            )
            log.error(message)
            print(message, flush=True)
    return found, written


def write_report(
    out: Path,
    results: dict[str, dict[str, list[CaseResult]]],
    extra: dict[str, dict[str, list[int]]],
    calibrations: dict[str, dict],
    max_moves: int,
    strip_cases: int,
    caption: str = "",
    notes: list[str] | None = None,
    prescans: Mapping[str, Mapping[str, CasePrescan]] | None = None,
    ceiling_settings: CeilingSettings | None = None,
    trained_poses: Mapping[str, Mapping[str, bool]] | None = None,
) -> dict:
    """Write every table and figure into ``out``; returns the metrics dict (also ``metrics.json``).

    ``calibrations``: env -> :class:`~pico_lab.active.calibration.Calibration` as a dict (tau per uncertainty
    kind, thresholds per policy and budget). ``notes``: lines printed under the table of ``active.md``
    (environments that ran fewer cases than requested, or none), kept in ``metrics["notes"]``. ``prescans``:
    env -> case id -> :class:`~pico_lab.active.prescan.CasePrescan` (None: no pre-scan; the ceiling's
    findable / clearable columns stay empty). ``trained_poses``: env -> pose key -> whether training images show
    that pose (:meth:`~pico_lab.active.env.ActiveEnv.trained_pose`): ``active_views.*`` splits the decisions by it."""
    rows = _rows(results, extra, max_moves)
    written = write_table(_formatted(rows, max_moves), out, "active", caption)
    if notes:
        with open(out / "active.md", "a") as handle:
            handle.write("\n" + "".join(f"- **Note** {note}\n" for note in notes))
    pd.DataFrame(rows).to_csv(out / "active_long.csv", index=False)
    kinds, views, tables = write_case_tables(out, results, max_moves, trained_poses)
    written += tables
    found, tables = write_ceiling_tables(out, results, calibrations, prescans, max_moves, ceiling_settings)
    written += tables
    taus = {}
    for env, by_policy in results.items():
        tau = (calibrations.get(env) or {}).get("tau", {})
        taus[env] = {p: tau.get(c[0].uncertainty_kind, math.nan) for p, c in by_policy.items() if c}
    written.append(uncertainty_figure(results, taus, max_moves, out / "fig6a_uncertainty.png"))
    written.append(accuracy_figure(results, max_moves, out / "fig6b_accuracy.png", extra))
    for env, by_policy in results.items():
        thresholds = (calibrations.get(env) or {}).get("thresholds", {})
        for policy, cases in by_policy.items():
            for result in cases[:strip_cases]:
                path = case_strip(
                    result,
                    (thresholds.get(policy) or [math.nan])[-1],
                    taus[env].get(policy, math.nan),
                    out / "strips" / env / policy / f"{result.case_id}.png",
                )
                if path is not None:
                    written.append(path)
    metrics = {
        "max_moves": max_moves,
        "calibration": calibrations,
        "rows": [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in row.items()} for row in rows],
        "kinds": kinds.to_dict(orient="records"),
        "views": views.to_dict(orient="records"),
        "files": sorted(str(p.relative_to(out)) for p in written),
        "notes": list(notes or []),
        "ceiling": {env: ceiling.to_dict() for env, ceiling in found.items()},
        "invalid": any(ceiling.invalid for ceiling in found.values()),
    }
    (out / "metrics.json").write_text(json.dumps(metrics, indent=2))
    return metrics
