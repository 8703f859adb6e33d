"""``policy=uncertainty_greedy``: the paper's p_{t+1} = argmin_p E[U(p)] (Algorithm 1, §3.6).

E[U(p)] is estimated without looking at unseen views:

    E[U(p)] = mu(p, light) + sum_i w_i(p) r_i / (prior_strength + sum_i w_i(p)),
    r_i = U_i - mu(p_i, light),   w_i(p) = exp(-d(p, p_i)^2 / (2 length_scale^2)),

where mu is the mean U of the starting views of the *normal calibration* cases at that pose and light
(:class:`~pico_lab.active.calibration.Calibration.prior`, linearly interpolated over the turntable
angle between recorded views), and the residuals r_i of the views this object has already shown
update the estimate nearby — a Gaussian-kernel (Nadaraya–Watson) correction shrunk towards the
prior by ``prior_strength``. Lights without a prior (e.g. ``I01+I07``) use the mean over their
component rigs, else over all rigs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from pico_lab.active.policy import Policy, Seen, nearest_move
from pico_lab.active.poses import Pose, pose_distance
from pico_lab.registry import register


def interpolate_circular(angle: float, table: dict[float, float]) -> float:
    """Linear interpolation of ``table`` (angle in degrees -> value) around the circle."""
    if not table:
        return math.nan
    keys = sorted(table)
    if len(keys) == 1:
        return table[keys[0]]
    angle = angle % 360.0
    below = max((k for k in keys if k <= angle), default=keys[-1])
    above = min((k for k in keys if k > angle), default=keys[0])
    span = (above - below) % 360.0 or 360.0
    t = ((angle - below) % 360.0) / span
    return (1 - t) * table[below] + t * table[above]


@register("policy", "uncertainty_greedy")
class UncertaintyGreedyPolicy(Policy):
    """Greedy in the estimated U; ``length_scale_deg`` and ``prior_strength`` shape the update."""

    def __init__(
        self,
        length_scale_deg: float = 45.0,
        prior_strength: float = 1.0,
        protocol: str = "paper",
        uncertainty: str = "eq7",
    ) -> None:
        super().__init__(protocol, uncertainty)
        if length_scale_deg <= 0 or prior_strength < 0:
            raise ValueError("policy.length_scale_deg must be > 0 and policy.prior_strength >= 0")
        self.length_scale_deg = float(length_scale_deg)
        self.prior_strength = float(prior_strength)
        self._table: dict[float, float] = {}
        self._fallback = math.nan

    def reset(self, context, rng) -> None:
        super().reset(context, rng)
        prior = self.calibration.prior_for(self.uncertainty) if self.calibration is not None else {}
        rigs = [r for r in context.rig.split("+") if r in prior] or sorted(prior)
        per_angle: dict[float, list[float]] = {}
        for rig in rigs:
            for view, value in prior[rig].items():
                per_angle.setdefault(Pose.from_view(view).angle_deg, []).append(value)
        self._table = {a: float(np.mean(v)) for a, v in per_angle.items()}
        values = list(self._table.values())
        self._fallback = float(np.mean(values)) if values else 0.0

    def prior(self, pose: Pose) -> float:
        value = interpolate_circular(pose.angle_deg, self._table)
        return self._fallback if math.isnan(value) else value

    def expected_uncertainty(self, pose: Pose, history: Sequence[Seen]) -> float:
        weights = np.array(
            [math.exp(-(pose_distance(pose, s.pose) ** 2) / (2 * self.length_scale_deg**2)) for s in history]
        )
        residuals = np.array([s.uncertainty - self.prior(s.pose) for s in history])
        return self.prior(pose) + float(weights @ residuals) / (self.prior_strength + float(weights.sum()))

    def select(self, history, options, peek=None):
        ordered = nearest_move(history[-1].pose, options)
        return min(ordered, key=lambda p: self.expected_uncertainty(p, history))
