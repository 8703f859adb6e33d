"""Fig. 6 of the paper from closed-loop results, and per-case strips.

- ``fig6a_uncertainty.png``: (a) U of the view the decision is made at with a budget of k moves, for the
  policies under the paper's protocol (box plots for ``paper``, medians for the others), with their tau:
  the "uncertainty collapse".
- ``fig6b_accuracy.png``: (b) accuracy after k moves with 95 % Wilson intervals, active policies
  as lines, passive models (deciding at the starting view) as horizontal lines.
- ``strips/<env>/<policy>/<case>.png``: the views a policy chose, each with its anomaly map, U and score.
"""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from pico_lab.active.loop import CaseResult  # noqa: E402
from pico_lab.active.poses import Pose  # noqa: E402
from pico_lab.metrics.closed_loop import wilson_interval  # noqa: E402

COLOURS = {
    "paper": "tab:red",
    "paper_map": "tab:orange",
    "evidence_seeking": "tab:brown",
    "oracle": "tab:purple",
    "random": "tab:blue",
    "coverage": "tab:green",
    "passive": "tab:gray",
}
FOCUS = "paper"


def _colour(name: str, k: int) -> str:
    return COLOURS.get(name.split(" ")[0], f"C{k % 10}")


def _env_panels(results: dict, max_moves: int):
    """One panel per environment: the figure, (axes, environment) pairs and the steps 0..max_moves."""
    envs = list(results)
    fig, axes = plt.subplots(1, len(envs), figsize=(5.2 * len(envs), 4), squeeze=False)
    return fig, list(zip(axes[0], envs)), np.arange(max_moves + 1)


def uncertainty_figure(
    results: dict[str, dict[str, list[CaseResult]]], taus: dict[str, dict[str, float]], max_moves: int, path: Path
) -> Path:
    """(a) U of the deciding view per step (budget of k moves) for each environment (one panel each); only
    policies under the paper's protocol, whose decisions U drives; ``taus``: env -> policy -> its tau."""
    fig, panels, steps = _env_panels(results, max_moves)
    for ax, env in panels:
        for k, (policy, cases) in enumerate(results[env].items()):
            done = [r for r in cases if r.failure is None]
            if not done or policy.startswith("passive") or done[0].protocol != "paper":
                continue
            values = [[r.uncertainty_at(s) for r in done] for s in steps]
            if policy == FOCUS:
                ax.boxplot(
                    values,
                    positions=steps,
                    widths=0.35,
                    showfliers=True,
                    patch_artist=True,
                    boxprops={"facecolor": "mistyrose", "edgecolor": COLOURS[FOCUS]},
                    medianprops={"color": COLOURS[FOCUS]},
                    flierprops={"markersize": 3},
                )
            ax.plot(
                steps,
                [np.median(v) for v in values],
                marker="o",
                color=_colour(policy, k),
                label=f"{policy} (median)",
                linewidth=1.5 if policy == FOCUS else 1.0,
            )
        for k, (policy, tau) in enumerate((taus.get(env) or {}).items()):
            if policy in results[env] and results[env][policy] and results[env][policy][0].protocol == "paper":
                ax.axhline(tau, color=_colour(policy, k), linestyle="--", linewidth=1,
                           label=rf"$\tau$ of {policy} (calibration)")
        ax.set(
            title=f"(a) uncertainty collapse — {env}",
            xlabel="re-orientations",
            ylabel=r"$\mathcal{U}$ at the deciding view",
            xticks=steps,
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def accuracy_figure(
    results: dict[str, dict[str, list[CaseResult]]],
    max_moves: int,
    path: Path,
    passive_extra: dict[str, dict[str, list[int]]] | None = None,
) -> Path:
    """(b) accuracy per step vs the passive baselines, one panel per environment."""
    fig, panels, steps = _env_panels(results, max_moves)
    for ax, env in panels:
        for k, (policy, cases) in enumerate(results[env].items()):
            done = [r for r in cases if r.failure is None]
            if not done:
                continue
            correct = np.array([r.correct() for r in done])
            acc = correct.mean(axis=0)
            if policy.startswith("passive"):
                ax.axhline(
                    acc[0],
                    color=_colour(policy, k),
                    linestyle=":",
                    linewidth=1.2,
                    label=f"{policy} {100 * acc[0]:.1f}%",
                )
                continue
            low, high = zip(*(wilson_interval(int(c), len(done)) for c in correct.sum(axis=0)))
            ax.errorbar(
                steps + 0.06 * (k - 2),
                acc,
                yerr=[acc - np.array(low), np.array(high) - acc],
                marker="o",
                capsize=3,
                color=_colour(policy, k),
                label=policy + (" (upper bound)" if policy == "oracle" else ""),
            )
        for k, (name, outcomes) in enumerate((passive_extra or {}).get(env, {}).items()):
            ax.axhline(
                np.mean(outcomes),
                color=f"C{(k + 5) % 10}",
                linestyle=":",
                linewidth=1.2,
                label=f"passive ({name}) {100 * np.mean(outcomes):.1f}%",
            )
        ax.set(
            title=f"(b) accuracy per step — {env}",
            xlabel="re-orientations",
            ylabel="accuracy",
            xticks=steps,
            ylim=(0, 1.02),
        )
        ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def case_strip(result: CaseResult, threshold: float, tau: float, path: Path) -> Path | None:
    """The views of one case (top) and their anomaly maps over them (bottom)."""
    if not result.images:
        return None
    n = len(result.images)
    fig, axes = plt.subplots(2, n, figsize=(2.4 * n, 5.6), squeeze=False)
    vmax = max(threshold, max(float(kept.anomaly_map.max()) for kept in result.images))
    decided = result.decided_at[-1] if result.decided_at else None
    for j, ((image, anomaly_map), step) in enumerate(zip(result.images, result.steps)):
        pose = Pose.from_dict(step.pose)
        h, w = anomaly_map.shape
        shown = image if image.shape[:2] == (h, w) else _resize(image, (h, w))
        axes[0, j].imshow(image)
        axes[1, j].imshow(shown)
        axes[1, j].imshow(anomaly_map, cmap="jet", alpha=0.5, vmin=float(anomaly_map.min()), vmax=vmax)
        mark = " ◀ decided" if j == decided else ""
        axes[0, j].set_title(f"t={j}  {pose.label()}{mark}", fontsize=8)
        flag = "<τ" if step.uncertainty < tau else "≥τ"
        axes[1, j].set_xlabel(
            f"U={step.uncertainty:.3g} ({flag})  s={step.score:.3g}  cov={step.coverage:.2f}", fontsize=7
        )
        for ax in axes[:, j]:
            ax.set_xticks([])
            ax.set_yticks([])
    decision = result.decisions[-1] if result.decisions else None
    verdict = {None: "failed", 1: "anomalous", 0: "normal"}[decision]
    truth = "defective" if result.label else "normal"
    ok = "correct" if decision == result.label else "wrong"
    fig.suptitle(
        f"{result.case_id} ({result.category}, {truth}, {result.kind}: {result.reason}) — {result.policy}: "
        f"{verdict} ({ok}), stop={result.stop}",
        fontsize=9,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def _resize(image: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    import cv2

    return cv2.resize(image, size[::-1], interpolation=cv2.INTER_AREA)
