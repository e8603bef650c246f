"""From the headset's reference space (OpenXR/WebXR: right-handed, y up, -z forward, metres) to the cell frame
(right-handed, z up, x forward).

Axes: x_cell = -z_xr, y_cell = -x_xr, z_cell = y_xr, i.e. v_cell = C v_xr with the proper rotation C below
(det +1, so handedness is kept). A controller rotation is re-expressed in the cell's axes by the change of basis
R = C R_xr C^T: a controller at rest in XR (pointing along -z_xr) is at rest in the cell (pointing along +x).

The operator placement is the pose of the XR reference-space origin in the cell frame, after the change of axes:
an offset and a yaw about the cell's z axis. The full map is p = offset + Rz(yaw) C p_xr,
R = Rz(yaw) C R_xr C^T; :func:`cell_to_xr` is its exact inverse (used by the headset simulator).
"""

from __future__ import annotations

import math

import numpy as np
from pydantic import BaseModel, ConfigDict

from schemas.ranges import AngleDeg, CoordinateM

from .transform import Transform

XR_TO_CELL = np.array(
    [
        [0.0, 0.0, -1.0],
        [-1.0, 0.0, 0.0],
        [0.0, 1.0, 0.0],
    ]
)


class OperatorPlacement(BaseModel):
    """Where the XR reference-space origin sits in the cell frame: ``offset_xyz`` [m] and ``yaw_deg`` about z."""

    model_config = ConfigDict(extra="forbid", frozen=True)
    offset_xyz: tuple[CoordinateM, CoordinateM, CoordinateM] = (0.0, 0.0, 0.0)
    yaw_deg: AngleDeg = 0.0

    def transform(self) -> Transform:
        """T_cell_xrorigin with the XR axes already swapped for the cell's."""
        half = math.radians(self.yaw_deg) / 2.0
        return Transform.from_quat((0.0, 0.0, math.sin(half), math.cos(half)), self.offset_xyz)


def xr_to_cell(xr: Transform, placement: OperatorPlacement | Transform = OperatorPlacement()) -> Transform:
    """A controller pose in the headset's reference space -> the same pose in the cell frame, in cell axes.
    ``placement`` may be given as its transform (the bridge computes it once).

    In plain floats: the change of basis C R_xr C^T turns the quaternion's axis by C and keeps its angle, so
    (x, y, z, w) -> (-z, -x, y, w), and C t = (-t_z, -t_x, t_y)."""
    x, y, z, w = xr.q
    tx, ty, tz = xr.t
    axes = Transform._of((-z, -x, y, w), (-tz, -tx, ty))
    origin = placement if isinstance(placement, Transform) else placement.transform()
    return origin @ axes


def cell_to_xr(cell: Transform, placement: OperatorPlacement = OperatorPlacement()) -> Transform:
    """Inverse of :func:`xr_to_cell`."""
    axes = placement.transform().inverse() @ cell
    return Transform(XR_TO_CELL.T @ axes.rotation @ XR_TO_CELL, XR_TO_CELL.T @ axes.translation)
