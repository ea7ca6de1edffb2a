"""The run loop's log: one JSON object per line, replayable.

Line 1 is a header (``format``, ``version``, the env config and observation layout the policy
runs with, the deploy settings, the policy's name); every further line is one tick:

``t_s`` (steady clock), ``inputs`` (every reading that arrived before the tick, enough to
rebuild the observation), ``obs`` (the observation, unless disabled), ``raw`` (the policy's
command in SI units, or null), ``cmd`` (the command sent to the wheels), ``state`` and
``reasons`` of the safety layer, ``policy_s`` (its compute time) and ``fault``.

NaN and infinities are written as JSON's common extensions ``NaN``/``Infinity`` (what REP 117
scans contain); :func:`read_log` reads them back. Lines are flushed every ``flush_every``
ticks, so an abrupt end loses at most those.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterator
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np

from accompany_gym.deploy.messages import EmtmPacket, ScanMsg, TwistMsg

FORMAT = "accompany-gym-deploy-log"
VERSION = 1


class LogError(ValueError):
    """A file is not a deploy log (or of an unknown version)."""


def reading_to_dict(r: Any) -> dict[str, Any]:
    if isinstance(r, EmtmPacket):
        return {"type": "emtm", **asdict(r)}
    if isinstance(r, ScanMsg):
        d = asdict(r)
        d["ranges"] = np.asarray(r.ranges, dtype=np.float64).tolist()
        return {"type": "scan", **d}
    if isinstance(r, TwistMsg):
        return {"type": "odom", **asdict(r)}
    raise TypeError(f"cannot log a {type(r).__name__}")


def reading_from_dict(d: dict[str, Any]) -> EmtmPacket | ScanMsg | TwistMsg:
    d = dict(d)
    kind = d.pop("type", None)
    if kind == "emtm":
        d["position_m"] = tuple(d["position_m"])
        d["quaternion_xyzw"] = tuple(d["quaternion_xyzw"])
        return EmtmPacket(**d)
    if kind == "scan":
        d["ranges"] = np.asarray(d["ranges"], dtype=np.float64)
        return ScanMsg(**d)
    if kind == "odom":
        return TwistMsg(**d)
    raise LogError(f"unknown reading type {kind!r} in the log")


def _plain(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    return x


class TickLog:
    """Writes a deploy log (see the module docstring). Use as a context manager."""

    def __init__(
        self,
        path: str | Path,
        header: dict[str, Any],
        log_observations: bool = True,
        flush_every: int = 30,
    ) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._f: IO[str] | None = self.path.open("w", encoding="utf-8")
        self.log_observations = log_observations
        self.flush_every = flush_every
        self._n = 0
        self._write({"format": FORMAT, "version": VERSION, **_plain(header)})

    def _write(self, obj: dict[str, Any]) -> None:
        if self._f is None:
            raise ValueError(f"the log {self.path} is closed")
        self._f.write(json.dumps(obj, separators=(",", ":")))
        self._f.write("\n")
        self._n += 1
        if self._n % self.flush_every == 0:
            self._f.flush()

    def tick(self, record: dict[str, Any]) -> None:
        rec = dict(record)
        rec["inputs"] = [reading_to_dict(r) for r in rec.get("inputs", ())]
        if not self.log_observations:
            rec.pop("obs", None)
        self._write(_plain(rec))

    def close(self) -> None:
        if self._f is not None:
            self._f.close()
            self._f = None

    def __enter__(self) -> TickLog:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def read_log(path: str | Path) -> tuple[dict[str, Any], Iterator[dict[str, Any]]]:
    """The header and an iterator over the ticks (inputs turned back into readings)."""
    p = Path(path)
    f = p.open(encoding="utf-8")
    first = f.readline()
    try:
        header = json.loads(first)
    except json.JSONDecodeError as exc:
        f.close()
        raise LogError(f"{p} is not a deploy log (line 1 is not JSON)") from exc
    if not isinstance(header, dict) or header.get("format") != FORMAT:
        f.close()
        raise LogError(f"{p} is not a deploy log (format {header.get('format')!r})")
    if header.get("version") != VERSION:
        f.close()
        raise LogError(f"{p}: log version {header.get('version')!r}, this reader knows {VERSION}")

    def ticks() -> Iterator[dict[str, Any]]:
        with f:
            for n, line in enumerate(f, start=2):
                if not line.strip():
                    continue
                try:
                    rec = json.loads(line)
                except json.JSONDecodeError:
                    if not line.endswith("\n"):
                        return  # the last line of an abruptly ended run
                    raise LogError(f"{p}:{n}: not JSON") from None
                rec["inputs"] = [reading_from_dict(d) for d in rec.get("inputs", ())]
                if "obs" in rec:
                    rec["obs"] = {k: np.asarray(v, np.float32) for k, v in rec["obs"].items()}
                yield rec

    return header, ticks()


def is_finite_command(cmd: Any) -> bool:
    return cmd is not None and all(math.isfinite(float(c)) for c in cmd)
