"""Job functions for the Ray backend tests (module-level, so Ray workers import them)."""

from __future__ import annotations

import os
from pathlib import Path


def square_or_die_once(job: tuple[int, str]) -> int:
    """``k * k``; the first attempt of job 3 kills its own worker process (no cleanup, as a
    crashed or OOM-killed worker), which Ray must run again."""
    k, marker_dir = job
    marker = Path(marker_dir) / f"attempt-{k}"
    if k == 3 and not marker.exists():
        marker.write_text(str(os.getpid()))
        os._exit(1)
    with open(Path(marker_dir) / "runs", "a") as f:
        f.write(f"{k}\n")
    return k * k
