"""A figure written as a PNG through the Agg canvas directly: no pyplot state or display involved, so the
offline tools may draw in worker processes or headless CI."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # matplotlib is imported by whoever draws, not by whoever imports a tool
    from matplotlib.figure import Figure


def save_figure(fig: Figure, path: Path, dpi: int = 110, tight: bool = False) -> Path:
    """``fig`` at ``path`` (its folder made), laid out tight first if asked."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    if tight:
        fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=dpi)
    return path
