"""The lighting survey of the active cell, made from ground truth before any detector scores a case.

For every defective object of the PiCo-Sim data set (rebuilt exactly as the data set renderer made it:
same generator, same defect; checked against the set's ``manifest.json``), under each of the data set's
lights and at each reachable candidate pose of the arm (:class:`plugins.envs.sim_arm.SimArmEnv`: the
capture views and the views between them), it counts the visible defect pixels and how many of them are
well lit (:mod:`pico_lab.sim.well_lit`: neither saturated, nor below the brightness floor, nor in attached or
cast shadow judged from the surface's orientation to the light). Poses at a capture angle are ``trained``
(a training image shows that view); the others are ``in_between`` and reported separately.

The rule it decides (fixed before the survey ran): the data set's own lights serve as the cell's lights
when at least ``rule.min_share`` of the defective (object, light) pairs under ``rule.lights`` (I04, I07)
have one reachable pose with at least ``washed_out_fraction`` of the (visible, at least ``hidden_pixels``)
defect washed out and another with at least ``well_lit_pixels`` well-lit defect pixels — the case the
active loop is for: a start that hides the defect in the light and a turn that shows it.

Outputs (``out_dir``): ``poses.csv.gz`` (one row per object, light and pose), ``pairs.csv.gz`` (one row per
object and light), ``survey.json`` (settings, the rule's inputs and outcome, timings) and ``survey.md``.
"""

from __future__ import annotations

import csv
import dataclasses
import gzip
import io
import json
import logging
import platform
import time
from collections.abc import Callable
from pathlib import Path

from pico_lab.active.hard_cases import HardCaseCriteria

log = logging.getLogger(__name__)

POSE_FIELDS = (
    "category", "object", "index", "defect_type", "light", "pose", "angle_deg", "trained", "reachable",
    "defect_pixels", "well_lit", "washed_out", "saturated", "dark", "attached", "cast",
)
PAIR_FIELDS = (
    "category", "object", "defect_type", "light", "reachable_poses", "visible_poses", "max_defect_pixels",
    "max_well_lit", "max_well_lit_trained", "max_washed_out", "washed_poses", "well_lit_poses", "meets_rule",
    "meets_rule_trained", "washed_only_in_between", "well_lit_only_in_between",
)


class SurveyError(RuntimeError):
    """The data set cannot be surveyed as asked (no manifest, an object that does not rebuild identically)."""


@dataclasses.dataclass(frozen=True)
class SurveyRule:
    """The decision rule: which lights, and the share of their defective pairs that must show the case."""

    lights: tuple[str, ...] = ("I04", "I07")
    min_share: float = 0.2

    @classmethod
    def from_dict(cls, values: dict | None) -> SurveyRule:
        values = dict(values or {})
        unknown = sorted(set(values) - {"lights", "min_share"})
        if unknown:
            raise ValueError(f"survey.rule: unknown key(s) {unknown}; known keys: lights, min_share")
        if "lights" in values:
            values["lights"] = tuple(values["lights"])
        rule = cls(**values)
        if not rule.lights or not 0 < rule.min_share <= 1:
            raise ValueError(f"survey.rule: expected a non-empty lights list and 0 < min_share <= 1, got {values}")
        return rule


def rebuild_ng_object(env, station, category: str, index: int) -> tuple[object, object, list[int]]:
    """The data set's NG object ``index`` of ``category`` applied to ``station``'s cell, with its defect:
    (object, defect, mask pixels per capture view), placed by the data set's own
    :func:`pico_lab.sim.dataset.place_object`."""
    from pico_lab.sim.dataset import NoVisibleDefect, place_object

    try:
        placed = place_object(station, env.sim, category, "NG", index, f"{index} (NG index)")
    except NoVisibleDefect as err:
        raise SurveyError(str(err)) from None
    return placed.obj, placed.defect, [int(m.sum()) for m in placed.masks]


def _check_against_manifest(record: dict | None, defect, pixels: list[int], where: str) -> None:
    if record is None:
        raise SurveyError(f"{where}: not in the data set's manifest.json")
    held = record.get("defect") or {}
    mask_pixels = [int(v.get("mask_pixels", -1)) for v in record.get("views", [])]
    anchor = defect.metadata()["anchor_m"]
    if held.get("type") != defect.kind or held.get("anchor_m") != anchor or mask_pixels != pixels:
        raise SurveyError(
            f"{where}: rebuilt defect ({defect.kind}, anchor {defect.metadata()['anchor_m']}, mask pixels {pixels}) "
            f"differs from the data set's ({held.get('type')}, anchor {held.get('anchor_m')}, {mask_pixels}); "
            "the survey would not be about the data set's objects"
        )


def survey_objects(
    env,
    objects: list[tuple[str, int]],
    lights: list[str],
    manifest: dict,
    split_shadows: bool = True,
    on_object: Callable[[int, float], None] | None = None,
) -> list[dict]:
    """Per-pose rows (:data:`POSE_FIELDS`) for the data set's NG objects ``objects`` ((category, index)) under
    ``lights``. ``env``: a set-up :class:`~plugins.envs.sim_arm.SimArmEnv` whose ``rigs`` include ``lights``
    (its cell, IK, candidate poses, criteria and :meth:`~plugins.envs.sim_arm.SimArmEnv.view_stats` are used:
    the survey measures as the hard-case gate does). Poses where the defect is not in view are not rendered
    (nothing of it can be lit). ``split_shadows``: also render the shadowless irradiance that tells attached
    from cast shadow (one more render per pose and light; the washed-out share is the same without it)."""
    from pico_lab.sim.ik import IKError

    views = {float(v) % 360.0 for v in env.sim.views}
    records = {(r["category"], r["status"], int(r["index"])): r for r in manifest.get("objects", [])}
    ng_names = {c: dict((i, name) for name, status, i in env.sim.object_plan(c) if status == "NG")
                for c in {c for c, _ in objects}}
    rows = []
    for k, (category, index) in enumerate(objects):
        start = time.perf_counter()
        station = env._station(category)
        obj, defect, pixels = rebuild_ng_object(env, station, category, index)
        name = ng_names[category][index]
        _check_against_manifest(records.get((category, "NG", index)), defect, pixels, f"{category}/NG/{name}")
        env._object = obj
        cell = station.cell
        for pose in env.candidates():
            base = {"category": category, "object": name, "index": index, "defect_type": defect.kind,
                    "pose": pose.key, "angle_deg": pose.angle_deg, "trained": int(pose.angle_deg in views)}
            try:
                q = env._solve(station, pose)
            except (IKError, ValueError):
                rows += [{**base, "light": light, "reachable": 0} for light in lights]
                continue
            cell.set_arm_qpos(q)
            mask, _ = env._masks(station)
            n = int(mask.sum())
            for light in lights:
                row = {**base, "light": light, "reachable": 1, "defect_pixels": n, "well_lit": 0, "washed_out": 0.0,
                       "saturated": 0.0, "dark": 0.0, "attached": 0.0, "cast": 0.0}
                if n:  # a defect not in view is not rendered: nothing of it can be lit
                    env._set_lights(cell, light)
                    stats = env.view_stats(station, 1, split_shadows)
                    row.update(
                        well_lit=stats["defect_well_lit"], washed_out=stats["defect_washed_out"],
                        saturated=stats["defect_glare"], dark=stats["defect_dark"],
                        attached=stats["defect_attached"] if split_shadows else "",
                        cast=stats["defect_cast"] if split_shadows else "",
                    )
                rows.append(row)
        if on_object is not None:
            on_object(k, time.perf_counter() - start)
    return rows


def pair_summary(rows: list[dict], criteria: HardCaseCriteria) -> list[dict]:
    """One row per (object, light) (:data:`PAIR_FIELDS`): does some reachable pose wash out at least
    ``washed_out_fraction`` of the visible defect (at least ``hidden_pixels``) and another show at least
    ``well_lit_pixels`` well-lit defect pixels — over all reachable poses, and over the trained ones only."""
    pairs: dict[tuple, list[dict]] = {}
    for row in rows:
        pairs.setdefault((row["category"], row["object"], row["light"]), []).append(row)
    out = []
    for (category, name, light), poses in pairs.items():
        reach = [p for p in poses if p.get("reachable")]
        washed = [p for p in reach if p["defect_pixels"] >= criteria.hidden_pixels
                  and p["washed_out"] >= criteria.washed_out_fraction]
        lit = [p for p in reach if p["well_lit"] >= criteria.well_lit_pixels]

        def meets(washed_poses, lit_poses) -> bool:
            return any(a["pose"] != b["pose"] for a in washed_poses for b in lit_poses)

        trained = [p for p in lit if p["trained"]]
        out.append({
            "category": category, "object": name, "defect_type": poses[0]["defect_type"], "light": light,
            "reachable_poses": len(reach), "visible_poses": sum(p["defect_pixels"] > 0 for p in reach),
            "max_defect_pixels": max((p["defect_pixels"] for p in reach), default=0),
            "max_well_lit": max((p["well_lit"] for p in reach), default=0),
            "max_well_lit_trained": max((p["well_lit"] for p in reach if p["trained"]), default=0),
            "max_washed_out": max((p["washed_out"] for p in reach if p["defect_pixels"] >= criteria.hidden_pixels),
                                  default=0.0),
            "washed_poses": " ".join(p["pose"] for p in washed), "well_lit_poses": " ".join(p["pose"] for p in lit),
            "meets_rule": int(meets(washed, lit)),
            "meets_rule_trained": int(meets([p for p in washed if p["trained"]], trained)),
            "washed_only_in_between": int(bool(washed) and not any(p["trained"] for p in washed)),
            "well_lit_only_in_between": int(bool(lit) and not trained),
        })
    return out


def rule_outcome(pairs: list[dict], rule: SurveyRule, criteria: HardCaseCriteria) -> dict:
    """The rule's inputs and outcome: per light, the share of defective pairs meeting it (all reachable poses,
    and trained poses only); ``holds`` from the pairs under ``rule.lights`` over all reachable poses."""
    per_light = {}
    for light in sorted({p["light"] for p in pairs}):
        mine = [p for p in pairs if p["light"] == light]
        per_light[light] = {
            "pairs": len(mine),
            "meeting": sum(p["meets_rule"] for p in mine),
            "share": round(sum(p["meets_rule"] for p in mine) / len(mine), 4),
            "meeting_trained_only": sum(p["meets_rule_trained"] for p in mine),
            "share_trained_only": round(sum(p["meets_rule_trained"] for p in mine) / len(mine), 4),
            "with_a_washed_out_pose": sum(bool(p["washed_poses"]) for p in mine),
            "with_a_well_lit_pose": sum(bool(p["well_lit_poses"]) for p in mine),
            "washed_out_only_in_between": sum(p["washed_only_in_between"] for p in mine),
            "well_lit_only_in_between": sum(p["well_lit_only_in_between"] for p in mine),
        }
    ruled = [p for p in pairs if p["light"] in rule.lights]
    missing = [light for light in rule.lights if light not in per_light]
    share = sum(p["meets_rule"] for p in ruled) / len(ruled) if ruled else float("nan")
    share_trained = sum(p["meets_rule_trained"] for p in ruled) / len(ruled) if ruled else float("nan")
    return {
        "rule": (
            f"the data set's lights serve when >= {rule.min_share:.0%} of the defective (object, light) pairs under "
            f"{'/'.join(rule.lights)} have one reachable pose with >= {criteria.washed_out_fraction:.0%} of the "
            f"defect washed out (>= {criteria.hidden_pixels} defect pixels in view) and another with >= "
            f"{criteria.well_lit_pixels} well-lit defect pixels"
        ),
        "lights": list(rule.lights),
        "lights_not_surveyed": missing,
        "min_share": rule.min_share,
        "pairs": len(ruled),
        "meeting": sum(p["meets_rule"] for p in ruled),
        "share": round(share, 4) if ruled else None,
        "holds": bool(ruled) and not missing and share >= rule.min_share,
        "share_trained_only": round(share_trained, 4) if ruled else None,
        "holds_trained_only": bool(ruled) and not missing and share_trained >= rule.min_share,
        "per_light": per_light,
    }


def _csv_gz(path: Path, rows: list[dict], fields: tuple[str, ...]) -> None:
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=list(fields), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    tmp = path.with_suffix(".tmp")
    with gzip.GzipFile(tmp, "wb", mtime=0) as handle:  # mtime 0: the same rows give the same bytes
        handle.write(text.getvalue().encode())
    tmp.replace(path)


def _markdown(meta: dict, outcome: dict, pairs: list[dict]) -> str:
    lines = [
        "# Lighting survey of the active cell", "",
        f"- data set: `{meta['dataset']}`; {meta['objects']} defective objects ({meta['scope']}), lights "
        f"{', '.join(meta['lights'])}, {meta['poses']} candidate poses ({meta['trained_poses']} trained, "
        f"{meta['poses'] - meta['trained_poses']} in between)",
        f"- criteria: {meta['criteria_line']}",
        f"- rule: {outcome['rule']}",
        f"- outcome: {outcome['meeting']} of {outcome['pairs']} pairs = "
        + (f"{outcome['share']:.1%}" if outcome["share"] is not None else "n/a")
        + f" -> the rule {'holds' if outcome['holds'] else 'does not hold'}"
        + (f" (lights not surveyed: {outcome['lights_not_surveyed']})" if outcome["lights_not_surveyed"] else ""),
        f"- trained poses only: {outcome['share_trained_only']} -> "
        f"{'holds' if outcome['holds_trained_only'] else 'does not hold'}",
        f"- render: {meta['seconds']} s for {meta['objects']} objects ({meta['seconds_per_object']} s each), "
        f"{meta['machine']}; command: `{meta['command']}`; code: {meta.get('commit') or 'unknown'}", "",
        "| light | pairs | meeting the rule | share | trained poses only | a washed-out pose | a well-lit pose "
        "| washed out only in between | well lit only in between |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for light, v in outcome["per_light"].items():
        lines.append(
            f"| {light} | {v['pairs']} | {v['meeting']} | {v['share']:.1%} | {v['share_trained_only']:.1%} | "
            f"{v['with_a_washed_out_pose']} | {v['with_a_well_lit_pose']} | {v['washed_out_only_in_between']} | "
            f"{v['well_lit_only_in_between']} |"
        )
    types = sorted({p["defect_type"] for p in pairs})
    lines += ["", "Pairs meeting the rule by defect type (all surveyed lights):", "",
              "| defect type | pairs | meeting | with >= well-lit pixels somewhere |", "|---|---|---|---|"]
    for t in types:
        mine = [p for p in pairs if p["defect_type"] == t]
        lines.append(f"| {t} | {len(mine)} | {sum(p['meets_rule'] for p in mine)} | "
                     f"{sum(bool(p['well_lit_poses']) for p in mine)} |")
    return "\n".join(lines) + "\n"


def write_survey(out_dir: Path, rows: list[dict], pairs: list[dict], outcome: dict, meta: dict) -> dict:
    """``poses.csv.gz``, ``pairs.csv.gz``, ``survey.json`` and ``survey.md`` into ``out_dir``; returns the JSON."""
    from pico_lab.atomic_files import write_bytes_atomic, write_json_atomic

    out_dir.mkdir(parents=True, exist_ok=True)
    _csv_gz(out_dir / "poses.csv.gz", rows, POSE_FIELDS)
    _csv_gz(out_dir / "pairs.csv.gz", pairs, PAIR_FIELDS)
    payload = {**meta, "outcome": outcome}
    write_json_atomic(out_dir / "survey.json", payload, indent=1)
    write_bytes_atomic(out_dir / "survey.md", _markdown(meta, outcome, pairs).encode())
    return payload


def run_survey(
    sim: dict,
    data_dir: str | Path,
    env_config: dict,
    out_dir: str | Path,
    lights: list[str] | None = None,
    categories: list[str] | None = None,
    objects_per_category: int | None = None,
    rule: dict | None = None,
    split_shadows: bool = True,
    command: str = "",
    commit: str = "",
) -> dict:
    """Survey the data set ``sim`` (a ``data.sim`` dict, rendered under ``data_dir``) and write the outputs.

    ``env_config``: the ``sim_arm`` env's keys (candidate poses, criteria); ``lights``: null = the data set's
    illuminations; ``objects_per_category``: null = every NG object, N = the first N of each class (a
    deterministic subset)."""
    from pico_lab.active.env import EnvContext
    from pico_lab.sim.dataset import SimDatasetConfig
    from pico_lab.sim.lights import LIGHT_RIGS
    from plugins.envs.sim_arm import SimArmEnv

    config = SimDatasetConfig.from_dict(sim)
    root = Path(data_dir) / config.directory_name()
    manifest_path = root / "manifest.json"
    if not manifest_path.is_file():
        raise SurveyError(f"{manifest_path} not found: render the data set first (python -m pico_lab task=make_data)")
    lights = list(lights or config.illuminations)
    unknown = [light for light in lights if light not in LIGHT_RIGS]
    if unknown:
        raise ValueError(f"survey.lights: {unknown} unknown; known: {', '.join(LIGHT_RIGS)}")
    parsed_rule = SurveyRule.from_dict(rule)
    categories = list(categories or config.categories)
    if objects_per_category is not None and int(objects_per_category) < 1:
        raise ValueError(f"survey.objects_per_category={objects_per_category}: expected null or a positive integer")
    per_class = config.ng_objects if objects_per_category is None else min(int(objects_per_category), config.ng_objects)
    keys = {k: v for k, v in dict(env_config).items() if k != "_target_"}
    keys.update(rigs=lights, categories=categories)
    env = SimArmEnv(**keys)
    env.setup(EnvContext(data={"sim": config.to_dict(), "data_dir": str(data_dir)}, data_dir=str(data_dir)))
    manifest = json.loads(manifest_path.read_text())
    objects = [(c, i) for c in categories for i in range(per_class)]
    start = time.perf_counter()

    def progress(k: int, seconds: float) -> None:
        done = k + 1
        rate = (time.perf_counter() - start) / done
        eta = rate * (len(objects) - done)
        print(f"survey: {done}/{len(objects)} objects, {seconds:.1f} s this one, ETA {eta:.0f} s", flush=True)

    try:
        rows = survey_objects(env, objects, lights, manifest, split_shadows, progress)
    finally:
        env.close()
    seconds = time.perf_counter() - start
    pairs = pair_summary(rows, env.criteria)
    outcome = rule_outcome(pairs, parsed_rule, env.criteria)
    c = env.criteria
    meta = {
        "dataset": root.name,
        "scope": "every NG object" if per_class == config.ng_objects else f"the first {per_class} NG objects per class",
        "categories": categories,
        "objects": len(objects),
        "lights": lights,
        "poses": len(env.candidates()),
        "trained_poses": sum(p.angle_deg in {float(v) for v in config.views} for p in env.candidates()),
        "candidate_poses": [p.key for p in env.candidates()],
        "criteria": dataclasses.asdict(c),
        "criteria_line": (
            f"saturated: a channel or luma >= {c.saturation_level}; dark: luma < {c.brightness_floor:g}; shadow: "
            f"white-albedo irradiance < {c.shadow_irradiance:g} x the key light's; washed out >= "
            f"{c.washed_out_fraction:g} of >= {c.hidden_pixels} defect pixels; well lit >= {c.well_lit_pixels} pixels"
        ),
        "split_shadows": bool(split_shadows),
        "seconds": round(seconds, 1),
        "seconds_per_object": round(seconds / max(len(objects), 1), 2),
        "machine": platform.platform(),
        "command": command,
        "commit": commit,
        "finished": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
    payload = write_survey(Path(out_dir), rows, pairs, outcome, meta)
    print(_markdown(meta, outcome, pairs), flush=True)
    return payload
