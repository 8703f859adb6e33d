"""Moving the arm through physics: the position actuators drive the joints until they settle.

Data rendering teleports the arm to the IK solution (``InspectionCell.set_arm_qpos``): with gravity
compensation on the links and servo targets equal to the IK angles, the settled physical pose is
that same pose, and teleporting renders thousands of views in minutes. The active-evaluation loop
must not teleport (a move is part of what it evaluates): :func:`drive_to` sets the actuator targets and
steps ``mj_step`` until joint speeds and tracking errors fall below tolerance, as a real move would.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from pico_lab.sim.cell import InspectionCell


@dataclass(frozen=True)
class MoveResult:
    settled: bool
    steps: int
    seconds: float  # simulated time
    max_joint_error: float  # rad, |q - target| at the end
    max_joint_speed: float  # rad/s at the end


def drive_to(
    cell: InspectionCell,
    q_target: np.ndarray,
    max_seconds: float = 6.0,
    position_tol: float = 2e-3,
    speed_tol: float = 1e-2,
) -> MoveResult:
    """Command the arm's position actuators to ``q_target`` and simulate until settled (or timeout)."""
    m, d, idx = cell.model, cell.data, cell.index
    q_target = np.asarray(q_target, float)
    low, high = m.actuator_ctrlrange[idx.arm_actuators].T
    if np.any(q_target < low) or np.any(q_target > high):
        raise ValueError(f"joint targets {np.round(q_target, 3).tolist()} outside the actuator ranges")
    d.ctrl[idx.arm_actuators] = q_target
    d.ctrl[idx.gripper_actuator] = cell.cfg.gripper_ctrl
    steps = int(max_seconds / m.opt.timestep)
    error = speed = np.inf
    for step in range(1, steps + 1):
        mujoco.mj_step(m, d)
        if step % 10 == 0:
            error = float(np.abs(d.qpos[idx.arm_qpos] - q_target).max())
            speed = float(np.abs(d.qvel[idx.arm_dof]).max())
            if error < position_tol and speed < speed_tol:
                return MoveResult(True, step, step * m.opt.timestep, error, speed)
    return MoveResult(False, steps, steps * m.opt.timestep, error, speed)
