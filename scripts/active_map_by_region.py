"""Where PiCo's anomaly map puts its mass on the sim arm's hard-light views (README, active section).

Re-renders the oracle's views of ten cases of the whole run (four X02 defects, three X01 defects, three X02
normals), scores them with the run's detector (the comparison's PiCo seed-2 job) and prints the map's values by
region: the defect (ground truth), the object's reliably lit pixels (neither saturated nor luma <= 35), its dark
pixels, and the background. Writes ``map_by_region.txt`` and ``maps.png`` into the run's ``map_by_region/``.
Reads the run's committed ``cases_sim_arm.json`` and ``results.jsonl.gz``; needs the PiCo seed-2 checkpoint (not
committed: the comparison's job ``python -m pico_lab +experiment=baselines hydra.sweep.dir=outputs/reference/baselines
hydra.sweeper.params.seed=2 hydra.sweeper.params.model=pico`` writes it).

    python scripts/active_map_by_region.py   # ~2 min on 2 cores
"""

import json
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from pico_lab import registry  # noqa: E402
from pico_lab.active import experiment  # noqa: E402
from pico_lab.active.cases import Case  # noqa: E402
from pico_lab.active.coverage import reliable_pixels  # noqa: E402
from pico_lab.active.env import EnvContext  # noqa: E402
from pico_lab.active.poses import Pose  # noqa: E402
from pico_lab.active.records import read_records  # noqa: E402
from pico_lab.configs import compose_config  # noqa: E402
from pico_lab.data.records import resize_image  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
RUN = REPO / "outputs" / "reference" / "active" / "pico_seed2"
HERE = RUN / "map_by_region"  # where the outputs go
CKPT = "outputs/reference/baselines/+experiment=baselines,model=pico,seed=2/checkpoints/last.ckpt"  # from REPO
FIGURE = ["sim_arm-0002@240", "sim_arm-0018@270", "sim_arm-0000@240", "sim_arm-0001@60"]


def quantile(values: np.ndarray, q: float) -> float:
    return float(np.quantile(values, q)) if values.size else float("nan")


def at(mask: np.ndarray, shape: tuple[int, int]) -> np.ndarray:
    resized = resize_image(np.ascontiguousarray(mask.astype(np.uint8) * 255)[..., None], shape)
    return np.asarray(resized).reshape(shape) > 127


def main() -> None:
    registry.discover()
    cfg = compose_config(["+experiment=active", f'ckpt="{CKPT}"', "seed=2"])
    env = experiment.instantiate_plugins(cfg.active.envs, "env")["sim_arm"]
    env.setup(EnvContext(data=experiment.data_config(cfg), data_dir=str(cfg.paths.data_dir)))
    scorer = experiment.make_scorer(experiment.load_detector(str(REPO / CKPT), None), cfg.active)
    cases = {c["case_id"]: Case.from_dict(c) for c in json.loads((RUN / "cases_sim_arm.json").read_text())["cases"]}
    oracle = [r for r in read_records(RUN) if r["env"] == "sim_arm" and r["policy"] == "oracle"]
    picked = (
        [r for r in oracle if r["label"] == 1 and r["rig"] == "X02"][:4]
        + [r for r in oracle if r["label"] == 1 and r["rig"] == "X01"][:3]
        + [r for r in oracle if r["label"] == 0 and r["rig"] == "X02"][:3]
    )
    lines, shown = [], {}
    for record in picked:
        case = cases[record["case_id"]]
        env.reset(case)
        for step in record["steps"]:
            pose = Pose(step["pose"]["angle_deg"], tuple(step["pose"]["tilt_deg"]))
            view = env.peek(pose)
            scored = scorer(view.image, case.category, view.foreground)
            m = scored.anomaly_map
            shape = m.shape
            fg = at(view.foreground, shape) if view.foreground is not None else np.ones(shape, bool)
            lit = at(reliable_pixels(view.image), shape) & fg
            defect = at(view.mask, shape) if view.mask is not None and view.mask.any() else np.zeros(shape, bool)
            lines.append(
                f"{record['case_id']} {case.category:6s} label {record['label']} {record['rig']} "
                f"{pose.angle_deg:5.0f} deg  defect px {step['defect_pixels']:4d}  image score {scored.score:.3f} | "
                f"defect q50/max {quantile(m[defect], 0.5):.3f}/{quantile(m[defect], 1):.3f} | "
                f"lit object q50/q99/max {quantile(m[lit & ~defect], 0.5):.3f}/{quantile(m[lit & ~defect], 0.99):.3f}/"
                f"{quantile(m[lit & ~defect], 1):.3f} (n {int((lit & ~defect).sum())}) | "
                f"dark object q50/q99 {quantile(m[fg & ~lit & ~defect], 0.5):.3f}/"
                f"{quantile(m[fg & ~lit & ~defect], 0.99):.3f} | "
                f"background q50/q99 {quantile(m[~fg], 0.5):.3f}/{quantile(m[~fg], 0.99):.3f}"
            )
            print(lines[-1], flush=True)
            key = f"{record['case_id']}@{pose.angle_deg:.0f}"
            if key in FIGURE:
                shown[key] = (view.image, m, defect)
    env.close()
    (HERE / "map_by_region.txt").write_text(
        f"checkpoint {CKPT}; map values (the detector's 1 - cos map at the mask size) by region\n"
        + "\n".join(lines)
        + "\n"
    )
    fig, axes = plt.subplots(2, len(FIGURE), figsize=(3.5 * len(FIGURE), 7))
    for i, key in enumerate(FIGURE):
        image, m, defect = shown[key]
        axes[0, i].imshow(image)
        axes[0, i].set_title(key, fontsize=9)
        axes[1, i].imshow(m, cmap="jet", vmin=0.05, vmax=0.3)
        if defect.any():
            axes[1, i].contour(defect, levels=[0.5], colors="white", linewidths=0.8)
        axes[1, i].set_title("map, 0.05 (blue) to 0.3 (red); white: defect", fontsize=8)
        for a in axes[:, i]:
            a.set_xticks([]), a.set_yticks([])
    fig.tight_layout()
    fig.savefig(HERE / "maps.png", dpi=72)


if __name__ == "__main__":
    main()
