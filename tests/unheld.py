"""A bundled cell with D's free angle over the whole bound and switching sides: the UR5 cells hold D to B's side
(``free_angle.range_deg``; docs/results.md, "Where a UR5's own links meet"), and the tests of D's climbing and
side switches run on the D those cells held off."""

from kinematics.cell_model import CellModel


def unheld(cell: CellModel | str) -> CellModel:
    """The cell as it is where it sets no range; else the same cell with the range removed and switching on."""
    cell = CellModel.load(cell) if isinstance(cell, str) else cell
    fa = cell.config.free_angle
    if fa.range_deg is None:
        return cell
    return CellModel(cell.config.model_copy(update={"free_angle": fa.over_whole_bound()}))
