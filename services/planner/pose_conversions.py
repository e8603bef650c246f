"""How a planner step becomes messages: shared by the live planner service and the offline replay, so both
write logs that read the same."""

from __future__ import annotations

import numpy as np
import pinocchio as pin

from kinematics.cell_model import CellModel, se3_from_xyz_quat
from schemas.geometry import Pose
from schemas.messages import ArmDiagnostics, ManipStep

from .core.planner import StepOutput

MANIP_STEP: dict[int, ManipStep] = {0: "none", 1: "plus", -1: "minus"}


def se3_of(pose: Pose) -> pin.SE3:
    return se3_from_xyz_quat(pose.position.as_list(), pose.orientation.as_list())


def pose_of(m: pin.SE3) -> Pose:
    return Pose.from_xyz_quat(m.translation, pin.Quaternion(m.rotation).coeffs())


def arm_diagnostics(cell: CellModel, out: StepOutput) -> list[ArmDiagnostics]:
    solve_us = out.solve_time_s * 1e6  # one solve for all arms: each arm reports the cell's
    # m of the arm's own joints (a mobile base's left out: the m a fixed cell's arm has, the report's)
    m = out.manipulability if out.manipulability_arm is None else out.manipulability_arm
    return [
        ArmDiagnostics(
            arm=a.name,
            manipulability=float(m[i]),
            pos_err_m=float(out.pos_err[i]),
            rot_err_rad=float(out.rot_err[i]),
            free_angle_rad=float(out.free_angle[i]),
            iterations=int(out.iterations[i]),
            solve_time_us=float(solve_us),
            manip_step=MANIP_STEP[int(np.sign(out.manip_choice[i]))],
        )
        for i, a in enumerate(cell.arms)
    ]
