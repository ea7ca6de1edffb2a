"""Replay of recorded walks: the ETH/UCY text format and plain CSV.

ETH/UCY files (the package ships five: ``accompany_gym/data/ethucy/``, named in
:data:`accompany_gym.data.RECORDINGS`): whitespace-separated rows
``frame person_id x y [ignored...]``, one row per (frame, person), annotated every 0.4 s.
The frame step per annotation differs between scenes (10, or 6 in biwi_eth); it is detected
as the most common frame difference within the tracks.

CSV files: one track, columns ``t, x, y`` and optionally ``yaw`` (seconds, metres, radians),
with or without a header row.

Tracks are resampled to the simulation step with a C1 Catmull-Rom spline, smoothed with a
Gaussian kernel of ``smoothing_s``, and the heading is derived from the motion (held when the
person walks slower than 0.1 m/s) unless the CSV gives one.
"""

from __future__ import annotations

import itertools
import math
import os
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from accompany_gym.config import PersonConfig
from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.data import recording_path
from accompany_gym.humans.base import Motion, PersonState

HEADING_HOLD_SPEED_MPS = 0.1
#: What ``SideBySideReplay-v0`` replays when given neither ``recording`` nor ``path``: the
#: scene with the longest walking track (583 samples, 233 s).
DEFAULT_RECORDING = "crowds_zara02"


@dataclass(frozen=True)
class Track:
    """One recorded walk. ``t`` (N,) [s] strictly increasing from 0, ``xy`` (N, 2) [m],
    ``yaw`` (N,) [rad] or None when the recording has no heading."""

    person_id: int
    t: np.ndarray
    xy: np.ndarray
    yaw: np.ndarray | None
    #: Gaps longer than ``max_gap_s`` at which the recording was split (the longest part kept).
    gaps: int = 0
    #: When the track starts on the recording's clock [s] (its ``t`` counts from there).
    t0_s: float = 0.0

    @property
    def duration_s(self) -> float:
        return float(self.t[-1] - self.t[0])

    @property
    def distance_m(self) -> float:
        return float(np.sum(np.hypot(*np.diff(self.xy, axis=0).T)))


#: Replay files larger than this are refused (the shipped recordings are below 1 MB).
MAX_FILE_BYTES = 100 * 1024 * 1024


def _decode(raw: bytes, path: Path) -> str:
    """UTF-8 (with or without BOM), UTF-16 with a BOM, else Latin-1; binary files refused."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        try:
            return raw.decode("utf-16")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"replay file {str(path)!r}: broken UTF-16 ({exc.reason})") from exc
    if b"\x00" in raw:
        raise ConfigError(
            f"replay file {str(path)!r} is binary, not text: give an ETH/UCY .txt or a "
            "t,x,y[,yaw] CSV"
        )
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError:
        return raw.decode("latin-1")  # every byte decodes; a non-number fails below, clearly


def _read_table(path: Path) -> tuple[np.ndarray, bool]:
    try:
        size = path.stat().st_size
        if size > MAX_FILE_BYTES:
            raise ConfigError(
                f"replay file {str(path)!r} is {size / 2**20:.0f} MiB; at most "
                f"{MAX_FILE_BYTES / 2**20:.0f} MiB are read"
            )
        text = _decode(path.read_bytes(), path)
    except OSError as exc:
        raise ConfigError(f"cannot read replay file {str(path)!r}: {exc.strerror or exc}") from exc
    lines = [ln for ln in text.splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise ConfigError(f"replay file {str(path)!r} is empty")
    header = False
    first = lines[0].replace(",", " ").split()
    try:
        [float(x) for x in first]
    except ValueError:
        header = True
        lines = lines[1:]
    rows = []
    for i, ln in enumerate(lines):
        parts = ln.replace(",", " ").split()
        try:
            rows.append([float(x) for x in parts])
        except ValueError as exc:
            raise ConfigError(
                f"replay file {str(path)!r}, data line {i + 1}: not numbers: {ln.strip()!r}"
            ) from exc
    widths = {len(r) for r in rows}
    if not rows or min(widths) < 3:
        raise ConfigError(f"replay file {str(path)!r}: need at least 3 columns per row")
    width = min(widths)
    data = np.array([r[:width] for r in rows], dtype=np.float64)
    if not np.all(np.isfinite(data)):
        raise ConfigError(f"replay file {str(path)!r} contains non-finite numbers")
    return data, header


@lru_cache(maxsize=16)
def _load_cached(
    path: str,
    mtime: float,
    fmt: str,
    sample_period_s: float,
    max_gap_s: float = 2.0,
    max_duration_s: float = 3600.0,
    all_parts: bool = False,
) -> tuple[Track, ...]:
    p = Path(path)
    data, header = _read_table(p)
    if fmt == "auto":
        fmt = "csv" if (p.suffix.lower() == ".csv" or header) else "ethucy"
    if fmt == "csv":
        t = data[:, 0] - data[0, 0]
        dt = np.diff(t)
        if np.any(dt <= 0):
            raise ConfigError(f"replay CSV {path!r}: the time column must be strictly increasing")
        if len(dt) and dt.max() > max_gap_s:
            k = int(np.argmax(dt))
            raise ConfigError(
                f"replay CSV {path!r}: a gap of {dt[k]:.1f} s after t = {t[k]:.1f} s (at most "
                f"max_gap_s = {max_gap_s} s between rows); split the file there or raise "
                "replay max_gap_s"
            )
        if t[-1] > max_duration_s:
            raise ConfigError(
                f"replay CSV {path!r} spans {t[-1]:.0f} s, more than max_duration_s = "
                f"{max_duration_s:.0f} s"
            )
        yaw = np.unwrap(data[:, 3]) if data.shape[1] >= 4 else None
        return (Track(0, t, data[:, 1:3].copy(), yaw, 0, float(data[0, 0])),)
    if fmt != "ethucy":
        raise ConfigError(f"replay format must be 'auto', 'ethucy' or 'csv', got {fmt!r}")
    if data.shape[1] < 4:
        raise ConfigError(f"ETH/UCY file {path!r}: need columns frame, id, x, y")
    frames, ids = data[:, 0], data[:, 1]
    order = np.lexsort((frames, ids))
    frames, ids, xy = frames[order], ids[order], data[order][:, 2:4]
    diffs = np.diff(frames)[np.diff(ids) == 0]
    diffs = diffs[diffs > 0]
    if len(diffs) == 0:
        raise ConfigError(f"ETH/UCY file {path!r}: no track has two samples")
    values, counts = np.unique(np.round(diffs, 6), return_counts=True)
    frame_step = float(values[np.argmax(counts)])
    tracks = []
    for pid in np.unique(ids):
        sel = ids == pid
        f = frames[sel]
        if len(f) < 2:
            continue
        # Relative times as they always were (bit for bit); the start on the recording's clock.
        t_rel = (f - f[0]) / frame_step * sample_period_s
        start_s = float(f[0]) / frame_step * sample_period_s
        keep = np.concatenate([[True], np.diff(t_rel) > 0])
        t_rel, pts = t_rel[keep], xy[sel][keep]
        # A person who leaves the scene and comes back is two walks: split at gaps, keep the
        # longest part (a gap is never interpolated into a long straight walk), or every part.
        cuts = np.flatnonzero(np.diff(t_rel) > max_gap_s) + 1
        gaps = len(cuts)
        bounds = np.concatenate([[0], cuts, [len(t_rel)]])
        parts = list(itertools.pairwise(bounds))
        if not all_parts:
            parts = [max(parts, key=lambda ab: t_rel[ab[1] - 1] - t_rel[ab[0]])]
        for a, b in parts:
            t, part = (t_rel[a:b] - t_rel[a] if a else t_rel[a:b]), pts[a:b]
            if len(t) < 2:
                continue
            if t[-1] > max_duration_s:
                n = int(np.searchsorted(t, max_duration_s, side="right"))
                t, part = t[:n], part[:n]
            tracks.append(Track(int(pid), t, part, None, gaps, start_s + float(t_rel[a])))
    return tuple(tracks)


def load_tracks(
    path: str | os.PathLike[str],
    fmt: str = "auto",
    sample_period_s: float = 0.4,
    max_gap_s: float = 2.0,
    max_duration_s: float = 3600.0,
    all_parts: bool = False,
) -> tuple[Track, ...]:
    """All tracks of a recording (cached per path and modification time). ETH/UCY tracks are
    split at gaps longer than ``max_gap_s`` (the longest part kept, or with ``all_parts``
    every part as a track of the same id; :attr:`Track.gaps` counts the splits); a CSV with
    such a gap, or longer than ``max_duration_s``, is refused."""
    p = Path(path)
    try:
        mtime = p.stat().st_mtime
    except OSError as exc:
        raise ConfigError(f"cannot read replay file {str(p)!r}: {exc.strerror or exc}") from exc
    return _load_cached(
        str(p.resolve()), mtime, fmt, sample_period_s, max_gap_s, max_duration_s, all_parts
    )


def catmull_rom(t: np.ndarray, y: np.ndarray, t_new: np.ndarray) -> np.ndarray:
    """C1 cubic Hermite interpolation with Catmull-Rom (finite-difference) tangents."""
    m = np.gradient(y, t, axis=0)
    idx = np.clip(np.searchsorted(t, t_new, side="right") - 1, 0, len(t) - 2)
    h = (t[idx + 1] - t[idx])[:, None]
    s = ((t_new - t[idx])[:, None]) / h
    h00 = 2 * s**3 - 3 * s**2 + 1
    h10 = s**3 - 2 * s**2 + s
    h01 = -2 * s**3 + 3 * s**2
    h11 = s**3 - s**2
    return h00 * y[idx] + h10 * h * m[idx] + h01 * y[idx + 1] + h11 * h * m[idx + 1]


def _gaussian_smooth(y: np.ndarray, sigma_samples: float) -> np.ndarray:
    if sigma_samples < 0.5:
        return y
    half = int(math.ceil(3 * sigma_samples))
    k = np.exp(-0.5 * (np.arange(-half, half + 1) / sigma_samples) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(y[:1], half, axis=0), y, np.repeat(y[-1:], half, axis=0)])
    return np.stack([np.convolve(pad[:, j], k, mode="valid") for j in range(y.shape[1])], axis=1)


@dataclass(frozen=True)
class ResampledTrack:
    """A track at a fixed step: arrays of shape (N,) for ``x, y, yaw, v, w``."""

    person_id: int
    dt: float
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    v: np.ndarray
    w: np.ndarray
    #: When the track starts on the recording's clock [s].
    t0_s: float = 0.0

    @property
    def duration_s(self) -> float:
        return (len(self.x) - 1) * self.dt


def limit_heading(
    target: np.ndarray, dt: float, max_turn_rate_radps: float, max_turn_accel_radps2: float
) -> tuple[np.ndarray, np.ndarray]:
    """A heading (N,) [rad, unwrapped] that follows ``target`` as fast as the walk model
    allows, and its turn rate (N,) [rad/s]: |w| <= max_turn_rate, |dw/dt| <= max_turn_accel.

    Each step turns towards the target at the rate that can still stop on it
    (``sqrt(2 a |e|)``), capped at the turn-rate limit, reached within the turn-acceleration
    limit, and never past the target.
    """
    n = len(target)
    yaw = np.empty(n)
    w = np.empty(n)
    th = float(target[0])
    om = 0.0
    dw = max_turn_accel_radps2 * dt
    for k in range(n):
        e = float(target[k]) - th
        want = math.copysign(min(max_turn_rate_radps, math.sqrt(2 * max_turn_accel_radps2 * abs(e)), abs(e) / dt), e)
        om = min(max(want, om - dw), om + dw)
        th += om * dt
        yaw[k] = th
        w[k] = om
    return yaw, w


def resample(
    track: Track,
    dt: float,
    smoothing_s: float = 0.4,
    max_turn_rate_radps: float = 3.0,
    max_turn_accel_radps2: float = 12.0,
) -> ResampledTrack:
    """Resamples smoothly to step ``dt`` and derives speed, heading and turn rate.

    Without a recorded heading, the heading follows the direction of motion (held while the
    person nearly stands) within the walk model's turn-rate and turn-acceleration limits
    (:func:`limit_heading`): a person who stands and then walks off turns at most that fast.
    """
    n = int(math.floor(track.duration_s / dt)) + 1
    t_new = track.t[0] + dt * np.arange(n)
    xy = catmull_rom(track.t, track.xy, t_new)
    xy = _gaussian_smooth(xy, smoothing_s / dt)
    vel = np.gradient(xy, dt, axis=0)
    speed = np.hypot(vel[:, 0], vel[:, 1])
    if track.yaw is not None:
        yaw = catmull_rom(track.t, track.yaw[:, None], t_new)[:, 0]
    else:
        raw = np.arctan2(vel[:, 1], vel[:, 0])
        moving = speed >= HEADING_HOLD_SPEED_MPS
        if not np.any(moving):
            raw[:] = 0.0
        else:
            # Hold the last heading while (nearly) standing; before the first motion, the first.
            idx = np.where(moving, np.arange(n), 0)
            np.maximum.accumulate(idx, out=idx)
            first = int(np.argmax(moving))
            idx[:first] = first
            raw = raw[idx]
        target = _gaussian_smooth(np.unwrap(raw)[:, None], 0.1 / dt)[:, 0]
        yaw, w = limit_heading(target, dt, max_turn_rate_radps, max_turn_accel_radps2)
        wrapped = np.mod(yaw + math.pi, 2 * math.pi) - math.pi
        return ResampledTrack(
            track.person_id, dt, xy[:, 0].copy(), xy[:, 1].copy(), wrapped, speed, w, track.t0_s
        )
    w = np.gradient(yaw, dt)
    wrapped = np.mod(yaw + math.pi, 2 * math.pi) - math.pi
    return ResampledTrack(
        track.person_id, dt, xy[:, 0].copy(), xy[:, 1].copy(), wrapped, speed, w, track.t0_s
    )


@dataclass(frozen=True)
class ReplayConfig(ConfigBase):
    """Replay a recorded walk.

    Args:
        path: an ETH/UCY text file or a CSV file (see module docs).
        recording: instead of ``path``, the name of a shipped recording
            (:data:`accompany_gym.data.RECORDINGS`, e.g. ``"biwi_hotel"``); with neither,
            :data:`DEFAULT_RECORDING`.
        person_id: the track to replay; None picks the longest walking track.
        random_track: pick a random qualifying track on every reset instead.
        fmt: "auto" (by suffix / header), "ethucy" or "csv".
        min_duration_s, min_distance_m, min_mean_speed_mps: what counts as a walking track.
        smoothing_s: standard deviation of the Gaussian smoothing [s].
        sample_period_s: annotation period of ETH/UCY files [s].
        max_gap_s: a longer gap between samples splits an ETH/UCY track (the longest part
            is replayed) and is refused in a CSV [s].
        max_duration_s: longer tracks are cut (ETH/UCY) or refused (CSV) [s].
    """

    path: str = ""
    recording: str = ""
    person_id: int | None = None
    random_track: bool = False
    fmt: str = "auto"
    min_duration_s: float = 8.0
    min_distance_m: float = 5.0
    min_mean_speed_mps: float = 0.4
    smoothing_s: float = 0.4
    sample_period_s: float = 0.4
    max_gap_s: float = 2.0
    max_duration_s: float = 3600.0

    def __post_init__(self) -> None:
        if self.path and self.recording:
            raise ConfigError(
                f"replay: give recording=NAME or path=FILE, not both (got recording="
                f"{self.recording!r} and path={self.path!r})"
            )
        if not self.path and not self.recording:
            object.__setattr__(self, "recording", DEFAULT_RECORDING)
        if self.recording:
            recording_path(self.recording)  # unknown names list the known ones
        if self.fmt not in ("auto", "ethucy", "csv"):
            raise ConfigError(f"replay.fmt must be 'auto', 'ethucy' or 'csv', got {self.fmt!r}")
        if not self.sample_period_s > 0 or self.smoothing_s < 0:
            raise ConfigError("replay: sample_period_s must be > 0 and smoothing_s >= 0")
        if not (self.max_gap_s > 0 and 0 < self.max_duration_s <= 3600.0):
            raise ConfigError("replay: max_gap_s must be > 0 and max_duration_s in (0, 3600] s")
        if self.sample_period_s > self.max_gap_s:
            raise ConfigError("replay: sample_period_s must not exceed max_gap_s")


    @property
    def source(self) -> str:
        """The file replayed: ``path``, or the shipped file of ``recording``."""
        if self.recording:
            return str(recording_path(self.recording))
        return self.path

    @property
    def label(self) -> str:
        """How messages name the recording."""
        return self.recording or self.path


def _within_speed_limit(track: ResampledTrack, limits: PersonConfig) -> bool:
    """Speed and acceleration within the person's limits (turning is limited by resample)."""
    accel = np.abs(np.gradient(track.v, track.dt)) if len(track.v) > 1 else np.zeros(1)
    return (
        float(np.max(track.v)) <= limits.max_speed_mps + 1e-9
        and float(np.max(accel)) <= limits.max_accel_mps2 + 1e-9
    )


class ReplayMotion(Motion):
    """Plays a recorded track; the episode ends (``finished``) when the track does."""

    kinematic = True

    def __init__(self, cfg: ReplayConfig) -> None:
        self.cfg = cfg
        self.tracks = load_tracks(
            cfg.source, cfg.fmt, cfg.sample_period_s, cfg.max_gap_s, cfg.max_duration_s
        )
        self.track: ResampledTrack | None = None
        if cfg.person_id is not None and cfg.person_id not in {tr.person_id for tr in self.tracks}:
            ids = sorted(tr.person_id for tr in self.tracks)
            raise ConfigError(
                f"replay: person_id {cfg.person_id} is not in {cfg.label!r} "
                f"(it has {len(ids)} tracks, ids {ids[0]}..{ids[-1]})"
            )

    def _walking(self, limits: PersonConfig) -> list[Track]:
        c = self.cfg
        out = []
        for tr in self.tracks:
            if tr.duration_s < c.min_duration_s or tr.distance_m < c.min_distance_m:
                continue
            if tr.distance_m / tr.duration_s < c.min_mean_speed_mps:
                continue
            out.append(tr)
        return out

    def reset(self, rng: np.random.Generator, limits: PersonConfig, dt: float) -> None:
        c = self.cfg
        if c.person_id is not None:
            chosen = next(tr for tr in self.tracks if tr.person_id == c.person_id)
            if chosen.duration_s < 2 * dt or len(chosen.t) < 2:
                raise ConfigError(
                    f"replay: track {c.person_id} of {c.label!r} is too short to replay"
                )
            candidates = [chosen]
        else:
            candidates = self._walking(limits)
            if not candidates:
                raise ConfigError(
                    f"replay: {c.label!r} has no walking track of at least {c.min_duration_s} s "
                    f"and {c.min_distance_m} m; lower min_duration_s/min_distance_m or give person_id"
                )
            if c.random_track:
                # Draw among the tracks; one faster than the person's limit is set aside and
                # another drawn, so a reset never fails half-way through training.
                pool = list(candidates)
                while pool:
                    pick = pool.pop(int(rng.integers(len(pool))))
                    track = _resample_cached(pick, dt, c.smoothing_s, limits)
                    if _within_speed_limit(track, limits):
                        self.track = track
                        return
                raise ConfigError(
                    f"replay: every walking track of {c.label!r} is faster than "
                    f"PersonConfig.max_speed_mps={limits.max_speed_mps}; raise it "
                    "(person={'max_speed_mps': ...})"
                )
            candidates = [max(candidates, key=lambda tr: (tr.duration_s, tr.distance_m))]
        track = _resample_cached(candidates[0], dt, c.smoothing_s, limits)
        if not _within_speed_limit(track, limits):
            raise ConfigError(
                f"replay: track {track.person_id} of {c.label!r} reaches {np.max(track.v):.2f} m/s "
                f"or accelerates faster than PersonConfig.max_accel_mps2={limits.max_accel_mps2} "
                f"(max_speed_mps={limits.max_speed_mps}); choose another person_id"
            )
        self.track = track

    def start(self) -> PersonState:
        return self.state_at(0.0)

    def state_at(self, t: float) -> PersonState:
        tr = self.track
        if tr is None:
            raise RuntimeError("ReplayMotion.reset() must be called first")
        k = min(int(round(t / tr.dt)), len(tr.x) - 1)
        return PersonState(
            float(tr.x[k]), float(tr.y[k]), float(tr.yaw[k]), float(tr.v[k]), float(tr.w[k])
        )

    def intent(self, t: float, s: float, state: PersonState) -> tuple[float, float, float | None]:
        st = self.state_at(t)
        return st.v, st.w, st.yaw

    def finished(self, t: float) -> bool:
        return self.track is None or t >= self.track.duration_s - 1e-9

    def describe(self) -> str:
        tr = self.track
        if tr is None:
            return f"replay of {self.cfg.label}"
        return f"replay of {os.path.basename(self.cfg.label)} person {tr.person_id} ({tr.duration_s:.1f} s)"


_RESAMPLE_CACHE: dict[tuple[int, int, float, float, tuple[float, float]], ResampledTrack] = {}


def _resample_cached(
    track: Track, dt: float, smoothing_s: float, limits: PersonConfig
) -> ResampledTrack:
    yaw = b"" if track.yaw is None else track.yaw.tobytes()
    turn = (limits.max_turn_rate_radps, limits.max_turn_accel_radps2)
    key = (
        hash((track.t.tobytes(), track.xy.tobytes(), yaw, track.t0_s)),
        track.person_id,
        dt,
        smoothing_s,
        turn,
    )
    hit = _RESAMPLE_CACHE.get(key)
    if hit is None:
        if len(_RESAMPLE_CACHE) > 256:
            _RESAMPLE_CACHE.clear()
        hit = resample(track, dt, smoothing_s, *turn)
        _RESAMPLE_CACHE[key] = hit
    return hit
