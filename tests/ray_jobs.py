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


class CountsItsLoads:
    """A shared object that writes its worker's pid to ``<dir>/loads`` each time it is
    unpickled, so a test can count how often each worker received it."""

    def __init__(self, marker_dir: str, payload: int) -> None:
        self.marker_dir = marker_dir
        self.payload = payload

    def __getstate__(self) -> dict:
        return {"marker_dir": self.marker_dir, "payload": self.payload}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        with open(Path(self.marker_dir) / "loads", "a") as f:
            f.write(f"{os.getpid()}\n")


def plus_shared(job: int, shared: CountsItsLoads) -> tuple[int, int]:
    """``job + shared.payload`` and the worker's pid."""
    return job + shared.payload, os.getpid()
