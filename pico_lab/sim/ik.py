"""Inverse kinematics for object poses with ``mink`` (differential IK on the MuJoCo model).

A view is an object orientation at the inspection point: ``view_rotation`` turns the object about
the vertical axis as M2AD's turntable does (A000..A330) and optionally tilts it. :class:`ArmIK`
solves for the six UR5e joint angles that put the object frame there (``mink.FrameTask`` on the
object's site, a small ``PostureTask`` as regulariser, joint limits), iterating
``mink.solve_ik`` + ``Configuration.integrate_inplace`` until the pose error is below tolerance.
"""

from __future__ import annotations

from dataclasses import dataclass

import mink
import numpy as np

from pico_lab.sim.cell import InspectionCell
from pico_lab.sim.geometry import axis_angle_matrix, rot_z


def view_rotation(angle_deg: float, tilt_deg: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    """Object orientation for turntable angle ``angle_deg`` after a tilt about the object's x and y."""
    tilt = axis_angle_matrix([1, 0, 0], np.radians(tilt_deg[0])) @ axis_angle_matrix([0, 1, 0], np.radians(tilt_deg[1]))
    return rot_z(np.radians(angle_deg)) @ tilt


def _wrap_wrist(angle: float, margin: float = 0.0) -> float:
    """Shift ``angle`` by multiples of 2 pi into [-2 pi + margin, 2 pi] (UR5e wrist-3 range is +-2 pi)."""
    while angle < -2 * np.pi + margin:
        angle += 2 * np.pi
    while angle > 2 * np.pi:
        angle -= 2 * np.pi
    return angle


class IKError(RuntimeError):
    """The target pose was not reached within the iteration budget."""


@dataclass(frozen=True)
class IKConfig:
    max_iters: int = 400
    dt: float = 0.05
    position_tol: float = 2e-5  # m
    rotation_tol: float = 2e-4  # rad
    posture_cost: float = 1e-3
    damping: float = 1e-3
    solver: str = "daqp"


class ArmIK:
    """IK for the cell's arm; uses its own ``mink.Configuration`` (never touches ``cell.data``)."""

    def __init__(self, cell: InspectionCell, cfg: IKConfig | None = None) -> None:
        self.cell = cell
        self.cfg = cfg or IKConfig()
        self.configuration = mink.Configuration(cell.model)
        self.task = mink.FrameTask("object_frame", "site", position_cost=1.0, orientation_cost=1.0)
        self.posture = mink.PostureTask(cell.model, cost=self.cfg.posture_cost)
        self.limits = [mink.ConfigurationLimit(cell.model)]
        self.iterations = 0  # of the last solve
        self._ready: np.ndarray | None = None
        self.ready_pose()  # solved now, for the object the cell holds: seeds must not depend on later objects

    def ready_pose(self) -> np.ndarray:
        """Joint angles holding the object upright at the inspection point (view A000), solved once."""
        if self._ready is None:
            point = np.asarray(self.cell.cfg.inspection_point, float)
            self._ready = self.solve(view_rotation(0.0), point, self.cell.home_q)
            self._ready[5] = _wrap_wrist(self._ready[5], margin=np.radians(340.0))
        return self._ready

    def view_seed(self, angle_deg: float) -> np.ndarray:
        """A seed near the solution for turntable angle ``angle_deg``: the ready pose with wrist 3 turned.

        The object frame is rigidly attached to wrist 3, whose axis points down at the ready pose, so a
        turntable angle is (nearly) a wrist-3 rotation of the opposite sign; the seed keeps wrist 3
        inside its +-2 pi range for all of A000..A330.
        """
        seed = self.ready_pose().copy()
        seed[5] = _wrap_wrist(seed[5] - np.radians(angle_deg))
        return seed

    def solve_view(self, angle_deg: float, tilt_deg: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
        """Joint angles for a turntable view (and tilt) at the inspection point."""
        point = np.asarray(self.cell.cfg.inspection_point, float)
        return self.solve(view_rotation(angle_deg, tilt_deg), point, self.view_seed(angle_deg))

    def solve(self, rotation: np.ndarray, position: np.ndarray, seed_q: np.ndarray | None = None) -> np.ndarray:
        """Arm joint angles (6,) placing the object frame at ``position`` with ``rotation``."""
        cell, cfg = self.cell, self.cfg
        q = cell.data.qpos.copy()
        q[cell.index.arm_qpos] = cell.home_q if seed_q is None else seed_q
        self.configuration.update(q)
        self.posture.set_target_from_configuration(self.configuration)
        target = mink.SE3.from_rotation_and_translation(mink.SO3.from_matrix(rotation), np.asarray(position, float))
        self.task.set_target(target)
        for it in range(cfg.max_iters):
            error = self.task.compute_error(self.configuration)
            if np.linalg.norm(error[:3]) < cfg.position_tol and np.linalg.norm(error[3:]) < cfg.rotation_tol:
                self.iterations = it
                return self.configuration.q[cell.index.arm_qpos].copy()
            velocity = mink.solve_ik(
                self.configuration, [self.task, self.posture], cfg.dt, cfg.solver, damping=cfg.damping,
                limits=self.limits,
            )
            self.configuration.integrate_inplace(velocity, cfg.dt)
        raise IKError(
            f"IK did not reach position {np.round(position, 4).tolist()} within {cfg.max_iters} iterations "
            f"(position error {np.linalg.norm(error[:3]):.2e} m, rotation error {np.linalg.norm(error[3:]):.2e} rad)"
        )
