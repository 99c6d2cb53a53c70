"""The workers' housekeeping: temporaries that dead processes left in the shared data directory.

The library names its temporaries after their owner (:func:`owrt.writer.owner_tag`) and never
cleans up after others; the workers' periodic chores do, here.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from owrt.writer import TEMPORARY, _host_and_namespace, _start_ticks


def owner_gone(tag: str) -> bool:
    """True only when the owner is provably gone: same host and pid namespace as this process, and
    its pid is free, a zombie or another process. Temporaries of other hosts or containers are kept."""
    try:
        host, namespace, pid, ticks = tag.split(".")
    except ValueError:
        return False
    return f"{host}.{namespace}" == _host_and_namespace() and _start_ticks(int(pid)) != ticks


def remove_stale_temporaries(root: Path) -> int:
    """Delete the temporaries below ``root`` whose owner is provably gone; returns how many. Nothing
    inside a temporary is looked at, and what vanishes during the walk is skipped."""
    removed = 0
    for folder, directories, files in os.walk(root):  # os.walk skips what it cannot read
        temporaries = [n for n in directories + files if n.startswith(TEMPORARY)]
        directories[:] = [n for n in directories if not n.startswith(TEMPORARY)]
        for name in temporaries:
            if owner_gone(name[len(TEMPORARY) :].split("-", 1)[0]):
                path = Path(folder) / name
                if path.is_dir():
                    shutil.rmtree(path, ignore_errors=True)
                else:
                    path.unlink(missing_ok=True)
                removed += 1
    return removed
