"""Figures without pyplot: a :class:`matplotlib.figure.Figure` of its own, saved as PNG through Agg.

pyplot is never imported and ``matplotlib.use`` never called, so nothing global changes: a notebook
keeps its backend and pyplot's list of open figures, and a figure is freed with its last reference.
"""

from __future__ import annotations

from pathlib import Path

from owrt.writer import replace_atomically

SIZE_IN = (7.5, 6.5)
DPI = 100


def map_figure():
    """A figure of :data:`SIZE_IN` inches at :data:`DPI` (a PNG of 750 x 650 pixels) and its one axes."""
    from matplotlib.figure import Figure

    fig = Figure(figsize=SIZE_IN, dpi=DPI)
    return fig, fig.add_subplot()


def save_png(fig, path) -> Path:
    """``fig`` as a PNG at ``path``, written atomically (savefig picks Agg's canvas for PNG itself)."""
    return replace_atomically(Path(path), lambda target: fig.savefig(target, format="png"))
