"""What every sensor model shares: its own sample rate and latency, and seeded noise streams.

A sensor samples the world at its own rate (at the first physics step at or after each sample
time on its grid); a sample taken at ``t_s`` becomes visible at ``t_s + latency_s``. Reading
the sensor at time ``t`` gives the newest visible sample and its age ``t - t_s``.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from typing import Generic, TypeVar

import numpy as np

R = TypeVar("R")

_EPS_T = 1e-9


class SampleClock(Generic[R]):
    """Sample grid, latency queue and the newest visible reading of one sensor."""

    def __init__(self, rate_hz: float, latency_s: float) -> None:
        self.period_s = 1.0 / rate_hz
        self.latency_s = latency_s
        self.next_sample_t = 0.0
        self._k = 0
        self.pending: deque[tuple[float, float, R]] = deque()
        self.latest: R | None = None
        self.latest_t = -np.inf
        #: Called with (sample time, reading) for every reading as it becomes visible (the
        #: bag recorder listens here); None by default.
        self.listener: Callable[[float, R], None] | None = None

    def due(self, t: float) -> bool:
        return t + _EPS_T >= self.next_sample_t

    def push(self, t: float, reading: R) -> None:
        """Records a sample taken at ``t``; advances the grid past ``t``."""
        self.pending.append((t + self.latency_s, t, reading))
        if self.next_sample_t <= t + _EPS_T:
            # The next grid point after t: jump close to it, then step (a rate far above the
            # physics rate must not loop once per skipped grid point).
            k = max(self._k + 1, int((t + _EPS_T) / self.period_s) - 1)
            while k * self.period_s <= t + _EPS_T:
                k += 1
            self._k = k
            self.next_sample_t = k * self.period_s

    def seed_history(self, t_sample: float, reading: R) -> None:
        """Makes ``reading`` (taken at ``t_sample``) visible right away: the state at reset."""
        self.latest = reading
        self.latest_t = t_sample

    def release(self, t: float) -> Sequence[R]:
        """Readings that became visible by ``t`` since the last call, oldest first."""
        pending = self.pending
        if not pending or pending[0][0] > t + _EPS_T:
            return ()  # most control steps: nothing new
        out = []
        while pending and pending[0][0] <= t + _EPS_T:
            _, ts, reading = pending.popleft()
            self.latest = reading
            self.latest_t = ts
            out.append(reading)
            if self.listener is not None:
                self.listener(ts, reading)
        return out

    def read(self, t: float) -> tuple[R | None, float]:
        """The newest reading visible at ``t`` and its sample time (``-inf`` if none yet)."""
        self.release(t)
        return self.latest, self.latest_t


class NoiseStream:
    """Standard normals and uniforms drawn in blocks from one seeded generator.

    Drawing one number at a time from numpy costs about a microsecond a call; the sensors run
    every physics step, so they take numbers from a block instead. The sequence depends only
    on the seed, so episodes stay bit-for-bit reproducible (and pickle with their position).
    """

    def __init__(self, rng: np.random.Generator, block: int = 4096) -> None:
        self.rng = rng
        self.block = block
        # Python lists: indexing one is faster than indexing an array and converting. The
        # arrays hold the same numbers for compiled code (:attr:`positions`).
        self.normals_array = rng.standard_normal(block)
        self.uniforms_array = rng.random(block)
        self._normals: list[float] = self.normals_array.tolist()
        self._uniforms: list[float] = self.uniforms_array.tolist()
        self._i_n = 0
        self._i_u = 0

    def normal(self) -> float:
        i = self._i_n
        if i >= self.block:
            self.normals_array = self.rng.standard_normal(self.block)
            self._normals = self.normals_array.tolist()
            i = 0
        self._i_n = i + 1
        return self._normals[i]

    def uniform(self) -> float:
        i = self._i_u
        if i >= self.block:
            self.uniforms_array = self.rng.random(self.block)
            self._uniforms = self.uniforms_array.tolist()
            i = 0
        self._i_u = i + 1
        return self._uniforms[i]

    @property
    def positions(self) -> tuple[int, int]:
        """Where the next normal and the next uniform are in their blocks: compiled code may
        take the numbers from there to the block's end (``normals_array[i_normal:]``,
        ``uniforms_array[i_uniform:]``) and hand back the new positions (:meth:`advance`); the
        sequence stays the one :meth:`normal` and :meth:`uniform` give."""
        return self._i_n, self._i_u

    def advance(self, i_normal: int, i_uniform: int) -> None:
        """Sets the positions compiled code reached (within the current blocks)."""
        self._i_n = i_normal
        self._i_u = i_uniform
