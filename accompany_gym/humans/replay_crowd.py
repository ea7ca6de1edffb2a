"""Replayed real crowds: the other people of a recording, walking as they were recorded.

The accompanied person replays one track of a recording (:class:`~accompany_gym.humans.replay.ReplayMotion`);
every other pedestrian tracked in the same time window becomes a bystander who walks exactly
where the recording says, on the recording's clock, whatever the robot does (not reactive,
as in SocNavBench's and CrowdNav's replays: a robot in someone's way is walked into, and the
metrics charge that to the bystander). Positions are the annotated ones, joined by the same
C1 Catmull-Rom spline as the person's track but not smoothed, so a bystander is at the
annotated point at every annotation time. Before a pedestrian enters the scene and after they
leave, their disc is parked far away (:data:`PARK_M`), where nothing senses it.

The person's own companions in the recording are left out: pedestrians who walk with them
(over the time they share, a median distance below :data:`GROUP_DISTANCE_M` and a median
velocity difference below :data:`GROUP_VELOCITY_MPS`, or within 1.5 m half of the time). The
robot takes their place beside the person (:attr:`ReplayCrowd.companions` lists them); so
is anyone who stands within ``keep_clear_m`` of the robot's starting disc at the start.

Everything is precomputed at reset into one flat table; a step is a few array operations. The
crowd pickles as plain arrays.
"""

from __future__ import annotations

import math

import numpy as np

from accompany_gym.config import CrowdConfig
from accompany_gym.humans.replay import ReplayConfig, ResampledTrack, catmull_rom, load_tracks

#: Where a bystander waits before entering and after leaving the recording [m].
PARK_M = 1.0e5
#: A median distance below this to the person, at a median velocity difference below
#: GROUP_VELOCITY_MPS, over the time they share: walking with them [m], [m/s].
GROUP_DISTANCE_M = 3.0
GROUP_VELOCITY_MPS = 0.4


class ReplayCrowd:
    """The recording's other pedestrians over the person's track, stepped at ``dt``.

    Args:
        cfg: the crowd's config (``radius_m`` is used).
        replay: the replay config of the person's recording.
        person: the person's resampled track (its ``t0_s`` anchors the window).
        dt: the physics step [s].
        duration_s: how long the episode may last [s] (the window ends there or with the
            person's track, whichever is first).
        robot: (x, y, radius) of the robot at the start: nobody starts in contact with it.
    """

    def __init__(
        self,
        cfg: CrowdConfig,
        replay: ReplayConfig,
        person: ResampledTrack,
        dt: float,
        duration_s: float,
        robot: tuple[float, float, float] | None = None,
    ) -> None:
        self.cfg = cfg
        self.dt = dt
        tracks = load_tracks(
            replay.source,
            replay.fmt,
            replay.sample_period_s,
            replay.max_gap_s,
            replay.max_duration_s,
            all_parts=True,
        )
        self.t0_s = person.t0_s
        n_steps = int(math.floor(min(duration_s, person.duration_s) / dt + 1e-9)) + 1
        t_end = self.t0_s + (n_steps - 1) * dt
        starts, ends, offsets, chunks, ids = [], [], [], [], []
        companions: list[int] = []
        total = 0
        for tr in tracks:
            if tr.person_id == person.person_id:
                continue
            a, b = tr.t0_s, tr.t0_s + tr.duration_s
            if b < self.t0_s or a > t_end:
                continue
            k0 = max(int(math.ceil((a - self.t0_s) / dt - 1e-9)), 0)
            k1 = min(int(math.floor((b - self.t0_s) / dt + 1e-9)), n_steps - 1)
            if k1 < k0:
                continue
            local = self.t0_s + dt * np.arange(k0, k1 + 1) - a
            xy = catmull_rom(tr.t, tr.xy, np.clip(local, 0.0, tr.duration_s))
            kp = np.minimum(np.arange(k0, k1 + 1), len(person.x) - 1)
            dist = np.hypot(xy[:, 0] - person.x[kp], xy[:, 1] - person.y[kp])
            vel = np.gradient(xy, dt, axis=0) if len(xy) > 1 else np.zeros_like(xy)
            dv = np.hypot(
                vel[:, 0] - person.v[kp] * np.cos(person.yaw[kp]),
                vel[:, 1] - person.v[kp] * np.sin(person.yaw[kp]),
            )
            walks_with = (
                float(np.median(dist)) < GROUP_DISTANCE_M
                and float(np.median(dv)) < GROUP_VELOCITY_MPS
            ) or float(np.mean(dist < 1.5)) >= 0.5
            in_the_way = (
                robot is not None
                and k0 == 0
                and math.hypot(xy[0, 0] - robot[0], xy[0, 1] - robot[1])
                < robot[2] + cfg.radius_m + cfg.keep_clear_m
            )
            if walks_with or in_the_way:
                companions.append(tr.person_id)
                continue
            starts.append(k0)
            ends.append(k1 + 1)
            offsets.append(total)
            chunks.append(xy)
            ids.append(tr.person_id)
            total += len(xy)
        self.person_ids = np.array(ids, dtype=np.int64)
        self.companions = tuple(sorted(set(companions)))
        self._start = np.array(starts, dtype=np.int64)
        self._end = np.array(ends, dtype=np.int64)
        self._offset = np.array(offsets, dtype=np.int64)
        self._table = np.concatenate(chunks) if chunks else np.zeros((0, 2))
        n = len(ids)
        self._park = np.column_stack([np.full(n, PARK_M), 10.0 * np.arange(n)])
        self.n_steps = n_steps
        self.k = 0
        self.positions = self._at(0)
        self.velocities = np.zeros((n, 2))

    @property
    def count(self) -> int:
        """The number of bystanders (every pedestrian who appears during the window)."""
        return len(self.person_ids)

    def active(self, k: int | None = None) -> np.ndarray:
        """(n,) bool: who is in the scene at step ``k`` (default: now)."""
        k = self.k if k is None else k
        return (self._start <= k) & (k < self._end)

    def _at(self, k: int) -> np.ndarray:
        on = self.active(k)
        pos = self._park.copy()
        pos[on] = self._table[self._offset[on] + (k - self._start[on])]
        return pos

    def step(
        self,
        dt: float,
        person_xy_v: tuple[float, float, float, float],
        robot_xy_v: tuple[float, float, float, float],
    ) -> np.ndarray:
        """Advances one step (the person and the robot do not matter: nobody reacts)."""
        prev = self.positions
        self.k = min(self.k + 1, self.n_steps - 1)
        self.positions = self._at(self.k)
        moving = self.active() & self.active(self.k - 1)
        self.velocities = np.where(moving[:, None], (self.positions - prev) / self.dt, 0.0)
        return self.positions
