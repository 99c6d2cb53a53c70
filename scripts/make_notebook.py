"""Write docs/tutorial.ipynb from docs/tutorial.py ("# %%" cells; "# %% [markdown]" for prose).

Cell ids (nbformat 4.5) are their positions, cell-00, cell-01, ...: the same on every regeneration."""

from __future__ import annotations

import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def notebook(source: str) -> dict:
    """The notebook JSON for a percent-format script."""
    cells = []
    for chunk in source.split("# %%")[1:]:
        header, _, body = chunk.partition("\n")
        lines = body.strip("\n").splitlines()
        if header.strip() == "[markdown]":
            text = [line[2:] if line.startswith("# ") else line.lstrip("#") for line in lines]
            cells.append(
                {"cell_type": "markdown", "id": f"cell-{len(cells):02d}", "metadata": {}, "source": _lines(text)}
            )
        else:
            cells.append(
                {
                    "cell_type": "code",
                    "execution_count": None,
                    "id": f"cell-{len(cells):02d}",
                    "metadata": {},
                    "outputs": [],
                    "source": _lines(lines),
                }
            )
    return {
        "cells": cells,
        "metadata": {
            "kernelspec": {"display_name": "Python 3", "language": "python", "name": "python3"},
            "language_info": {"name": "python"},
        },
        "nbformat": 4,
        "nbformat_minor": 5,
    }


def _lines(lines: list[str]) -> list[str]:
    return [line + "\n" for line in lines[:-1]] + lines[-1:]


def main() -> None:
    text = json.dumps(notebook((ROOT / "docs" / "tutorial.py").read_text()), indent=1) + "\n"
    target = ROOT / "docs" / "tutorial.ipynb"
    if "--check" in sys.argv:
        sys.exit(0 if target.exists() and target.read_text() == text else "docs/tutorial.ipynb is out of date")
    target.write_text(text)


if __name__ == "__main__":
    main()
