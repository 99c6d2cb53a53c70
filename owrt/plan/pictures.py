"""A plan's pictures: the best server and the SINR, with the sites marked."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from owrt.plan.make import Plan


def write_pictures(plan: Plan, bands: np.ndarray, directory: Path, sector_count: int) -> None:
    """best_server.png (a colour per sector) and sinr.png, with the sites marked (750 x 650 pixels
    each; matplotlib's backend and pyplot are left alone: :mod:`owrt.figures`)."""
    import matplotlib
    from matplotlib.colors import ListedColormap

    from owrt import figures

    grid = plan.grid()
    west, east = grid.origin_m, grid.origin_m + grid.cells * grid.spacing_m
    east_m, north_m, _ = plan.frame.to_local([s.longitude for s in plan.sites], [s.latitude for s in plan.sites])
    colours = matplotlib.colormaps["tab20"].colors
    pictures = (
        (
            "best_server.png",
            bands[1],
            ListedColormap([colours[k % 20] for k in range(max(sector_count, 1))]),
            (-0.5, sector_count - 0.5),
            "serving sector",
            "best server",
        ),
        ("sinr.png", bands[2], "RdYlGn", (-10.0, 30.0), "SINR [dB]", "SINR"),
    )
    for name, image, cmap, (low, high), label, title in pictures:
        fig, ax = figures.map_figure()
        shown = ax.imshow(
            image,
            origin="lower",
            extent=(west, east, west, east),
            cmap=cmap,
            vmin=low,
            vmax=high,
            interpolation="nearest",
        )
        ax.plot(east_m, north_m, "^", color="black", markersize=7, markeredgecolor="white")
        for site, x, y in zip(plan.sites, east_m, north_m):
            ax.annotate(site.name, (x, y), textcoords="offset points", xytext=(5, 5), fontsize=7)
        bar = fig.colorbar(shown, ax=ax, label=label)
        if name == "best_server.png" and sector_count <= 30:
            bar.set_ticks(
                range(sector_count), labels=[s for site in plan.sites for s in site.sector_names()], fontsize=6
            )
        ax.set_title(f"{title}, {len(plan.sites)} sites, {plan.radio.frequency_hz / 1e9:g} GHz")
        ax.set_xlabel("east [m]")
        ax.set_ylabel("north [m]")
        ax.set_xlim(west, east)
        ax.set_ylim(west, east)
        fig.tight_layout()
        figures.save_png(fig, directory / name)
