"""The worker engine's own job code in a benchmark's process: the LLVM variant, a temporary data directory."""

from __future__ import annotations

import contextlib
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DATA = ROOT.parent / "shared" / "data"


@contextlib.contextmanager
def jobs():
    """``run(kind, job_id, request) -> result`` as a worker's engine runs a job, sources from ../shared/data."""
    sys.path.insert(0, str(ROOT))
    from owrt.rt import select_device
    from service.settings import Settings
    from service.worker import execute

    select_device("cpu")
    with tempfile.TemporaryDirectory() as data_dir:
        run = execute(Settings(data_dir=Path(data_dir), source_dir=DATA))
        yield lambda kind, job_id, request: run(kind, job_id, request, lambda stage, message: None)
