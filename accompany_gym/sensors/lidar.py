"""2-D scanning LiDAR: vectorised ray casting against discs and segments.

The scan follows ROS REP 117 before it is put into an observation: a hit gives its range
(plus Gaussian noise), ``+inf`` means no return within ``max_range_m``, ``NaN`` a dropped beam
(invalid), ``-inf`` a return closer than ``min_range_m``.
:func:`accompany_gym.observation.encode_scan` turns that into the observation's finite ranges.

Ray casting transforms the few obstacles into the sensor frame once, then intersects every
fixed beam direction with every disc and segment: :meth:`RayCaster.cast_numpy` in a handful of
numpy operations (the reference), :func:`_cast_kernel` in one compiled loop (the same
floating-point operations in the same order, so the same ranges bit for bit, a test), and
:func:`_cast_culled_kernel`, what the env runs for its evenly spaced fan: the same loop trying
each shape only on the beams within its angular extent (the same ranges bit for bit, a test;
at 360 beams about a quarter of the full loop's time). A per-beam pymunk query costs about 3 us
a beam, which is what the benchmark compares against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numba import njit

from accompany_gym.compiled import fma as _fma
from accompany_gym.config import LidarConfig
from accompany_gym.geometry import compose_pose
from accompany_gym.sensors.base import SampleClock


def beam_angles(cfg: LidarConfig) -> np.ndarray:
    """Beam angles in the sensor frame [rad], shape (num_beams,)."""
    return cfg.angle_min_rad + cfg.fov_rad / cfg.num_beams * np.arange(cfg.num_beams)


@njit(cache=True)
def _cast_kernel(
    x0: float,
    y0: float,
    c: float,
    s: float,
    cos_b: np.ndarray,
    sin_b: np.ndarray,
    centres: np.ndarray,
    radii: np.ndarray,
    segments: np.ndarray,
    rmax: float,
    out: np.ndarray,
) -> None:
    """:meth:`RayCaster.cast` as one loop; every operation as numpy's in :meth:`RayCaster.cast_numpy`.

    The foot point ``b`` of a beam on a disc is the only sum numpy hands to BLAS (the
    ``(B, 2) @ (2, N)`` product): its kernel rounds it as ``fma(sin, y, cos * x)`` for two
    discs or more and ``fma(cos, x, sin * y)`` for one (a matrix-vector product); the other
    sums are numpy's element-wise ones, rounded after each operation, as here (numba does not
    contract ``a * b + c`` unless asked to)."""
    nb = cos_b.shape[0]
    n = radii.shape[0]
    m = segments.shape[0]
    inf = np.inf
    px = np.empty(n)
    py = np.empty(n)
    cc = np.empty(n)
    for j in range(n):
        dx = centres[j, 0] - x0
        dy = centres[j, 1] - y0
        cc[j] = dx * dx + dy * dy - radii[j] * radii[j]
        px[j] = c * dx + s * dy
        py[j] = c * dy - s * dx
    sax = np.empty(m)
    say = np.empty(m)
    sex = np.empty(m)
    sey = np.empty(m)
    sxe = np.empty(m)
    for k in range(m):
        ax = segments[k, 0] - x0
        ay = segments[k, 1] - y0
        ex = segments[k, 2] - segments[k, 0]
        ey = segments[k, 3] - segments[k, 1]
        sax[k] = c * ax + s * ay
        say[k] = c * ay - s * ax
        sex[k] = c * ex + s * ey
        sey[k] = c * ey - s * ex
        sxe[k] = sax[k] * sey[k] - say[k] * sex[k]
    for i in range(nb):
        cb = cos_b[i]
        sb = sin_b[i]
        best = inf
        for j in range(n):
            if cc[j] <= 0.0:  # a sensor inside a disc sees it at range 0
                q = 0.0
            else:
                if n == 1:
                    b = _fma(cb, px[j], sb * py[j])
                else:
                    b = _fma(sb, py[j], cb * px[j])
                q = b * b - cc[j]
                if q < 0.0 or b <= 0.0:
                    q = inf
                else:
                    q = b - math.sqrt(q)
            if q < best:
                best = q
        for k in range(m):
            denom = cb * sey[k] - sb * sex[k]
            if abs(denom) < 1e-12:
                continue
            inv = 1.0 / denom
            t = sxe[k] * inv
            u = (sax[k] * sb - say[k] * cb) * inv
            if t < 0.0 or u < 0.0 or u > 1.0:
                continue
            if t < best:
                best = t
        out[i] = inf if best > rmax else best


#: Beams of margin on each side of a shape's angular extent in the culled cast: a beam this far
#: outside it misses the shape by far more than rounding can bridge (docstring below).
_CULL_MARGIN_BEAMS = 2.0


@njit(cache=True, inline="always")
def _beam_spans(
    lo: float, width: float, angle0: float, step: float, nb: int
) -> tuple[int, int, int, int]:
    """The beams whose angle lies in ``[lo, lo + width]`` (``width < 2 pi``), beam ``i`` at
    ``angle0 + i * step``: two index ranges ``[a0, a1)`` and ``[b0, b1)`` within ``[0, nb)``
    (the second the interval one turn round, for a fan that wraps)."""
    off = (lo - angle0) % (2.0 * math.pi)
    a0 = max(0, int(math.ceil(off / step)))
    a1 = min(nb, int(math.floor((off + width) / step)) + 1)
    b0 = max(0, int(math.ceil((off - 2.0 * math.pi) / step)))
    b1 = min(nb, int(math.floor((off + width - 2.0 * math.pi) / step)) + 1)
    return a0, a1, b0, b1


@njit(cache=True)
def _cast_culled_kernel(
    x0: float,
    y0: float,
    c: float,
    s: float,
    cos_b: np.ndarray,
    sin_b: np.ndarray,
    angle0: float,
    step: float,
    centres: np.ndarray,
    radii: np.ndarray,
    segments: np.ndarray,
    rmax: float,
    out: np.ndarray,
) -> None:
    """:func:`_cast_kernel` for a fan of evenly spaced beams (beam ``i`` at ``angle0 + i *
    step``), each shape tried only against the beams within its angular extent: the same
    ranges bit for bit (a test), in a fraction of the work.

    Every (beam, shape) pair it tries is computed with :func:`_cast_kernel`'s operations, and
    each beam's range is the minimum over the shapes, in any order; a pair it skips is a beam
    at least ``_CULL_MARGIN_BEAMS`` beams outside the shape's extent, a miss there: for a
    disc at distance ``d``, radius ``r`` (extent ``asin(r / d)`` about its direction), such a
    beam passes it at least ``d * sin(asin(r / d) + 2 step)`` from its centre, or points away
    from it (``b < -d sin(step / 2)``), by a margin of order ``d**2 * step**2`` against roundings
    of order ``1e-16 d**2``; a segment's extent is the arc between its ends' directions, the
    short way. A sensor inside a disc, or on or very near a segment's line, tries every beam."""
    nb = cos_b.shape[0]
    n = radii.shape[0]
    m = segments.shape[0]
    inf = np.inf
    two_pi = 2.0 * math.pi
    margin = _CULL_MARGIN_BEAMS * step
    for i in range(nb):
        out[i] = inf
    for j in range(n):
        dx = centres[j, 0] - x0
        dy = centres[j, 1] - y0
        ccj = dx * dx + dy * dy - radii[j] * radii[j]
        pxj = c * dx + s * dy
        pyj = c * dy - s * dx
        if ccj <= 0.0:  # a sensor inside a disc sees it at range 0
            for i in range(nb):
                if 0.0 < out[i]:
                    out[i] = 0.0
            continue
        d = math.sqrt(pxj * pxj + pyj * pyj)
        half = math.asin(min(radii[j] / d, 1.0)) + margin
        if not 2.0 * half < two_pi:  # (NaN too: every beam, as the full loop)
            a0, a1, b0, b1 = 0, nb, 0, 0
        else:
            a0, a1, b0, b1 = _beam_spans(math.atan2(pyj, pxj) - half, 2.0 * half, angle0, step, nb)
        for lo, hi in ((a0, a1), (b0, b1)):
            for i in range(lo, hi):
                if n == 1:
                    b = _fma(cos_b[i], pxj, sin_b[i] * pyj)
                else:
                    b = _fma(sin_b[i], pyj, cos_b[i] * pxj)
                q = b * b - ccj
                if q < 0.0 or b <= 0.0:
                    continue
                q = b - math.sqrt(q)
                if q < out[i]:
                    out[i] = q
    for k in range(m):
        ax = segments[k, 0] - x0
        ay = segments[k, 1] - y0
        ex = segments[k, 2] - segments[k, 0]
        ey = segments[k, 3] - segments[k, 1]
        sax = c * ax + s * ay
        say = c * ay - s * ax
        sex = c * ex + s * ey
        sey = c * ey - s * ex
        sxe = sax * sey - say * sex
        a_start = math.atan2(say, sax)
        arc = (math.atan2(say + sey, sax + sex) - a_start + math.pi) % two_pi - math.pi
        scale = (abs(sax) + abs(say) + abs(sex) + abs(sey)) ** 2
        if abs(sxe) <= 1e-9 * scale or not abs(arc) + 2.0 * margin < math.pi:
            a0, a1, b0, b1 = 0, nb, 0, 0  # the sensor on or near the segment's line
        else:
            lo_angle = (a_start if arc >= 0.0 else a_start + arc) - margin
            a0, a1, b0, b1 = _beam_spans(lo_angle, abs(arc) + 2.0 * margin, angle0, step, nb)
        for lo, hi in ((a0, a1), (b0, b1)):
            for i in range(lo, hi):
                cb = cos_b[i]
                sb = sin_b[i]
                denom = cb * sey - sb * sex
                if abs(denom) < 1e-12:
                    continue
                inv = 1.0 / denom
                t = sxe * inv
                u = (sax * sb - say * cb) * inv
                if t < 0.0 or u < 0.0 or u > 1.0:
                    continue
                if t < out[i]:
                    out[i] = t
    for i in range(nb):
        if out[i] > rmax:
            out[i] = inf


_F64 = np.dtype(np.float64)

#: No draws (noise or dropouts off): what the finishing kernel gets instead.
_NO_DRAWS = np.empty(0)


def finish_scan_numpy(
    ranges: np.ndarray,
    noise: np.ndarray,
    noise_std_m: float,
    drops: np.ndarray,
    dropout_prob: float,
    min_range_m: float,
    max_range_m: float,
) -> None:
    """True ranges (B,) -> a REP 117 scan, in place, in numpy (the reference of
    :func:`_finish_kernel`, which the sensor runs).

    ``noise``: standard normals (B,) or empty (no noise); ``drops``: uniforms (B,) or empty (no
    dropouts). Too close is decided on the true range and again after the noise (-inf); a noisy
    range past ``max_range_m`` is no return (+inf); a beam whose uniform is below
    ``dropout_prob`` is invalid (NaN)."""
    too_close = ranges < min_range_m
    if len(noise):
        ranges += noise_std_m * noise
        ranges[ranges > max_range_m] = np.inf
        too_close |= ranges < min_range_m
    if len(drops):
        ranges[drops < dropout_prob] = np.nan
    ranges[too_close] = -np.inf


@njit(cache=True)
def _finish_kernel(
    ranges: np.ndarray,
    noise: np.ndarray,
    noise_std_m: float,
    drops: np.ndarray,
    dropout_prob: float,
    min_range_m: float,
    max_range_m: float,
    observed: np.ndarray,
) -> None:
    """:func:`finish_scan_numpy` as one loop, the same operations per beam (bit for bit, a
    test); ``observed`` (B,) float32 gets the scan as the observation carries it,
    :func:`accompany_gym.observation.encode_scan` of the result (bit for bit, a test)."""
    has_noise = noise.shape[0] > 0
    has_drops = drops.shape[0] > 0
    for i in range(ranges.shape[0]):
        r = ranges[i]
        close = r < min_range_m
        if has_noise:
            r = r + noise_std_m * noise[i]
            if r > max_range_m:
                r = np.inf
            close = close or r < min_range_m
        if has_drops and drops[i] < dropout_prob:
            r = np.nan
        if close:
            r = -np.inf
        ranges[i] = r
        # encode_scan: NaN and +inf fail "r <= max" and read max range; -inf reads 0.
        e = r if r <= max_range_m else max_range_m
        observed[i] = e if e >= 0.0 else 0.0


def _even_fan(angles: np.ndarray) -> tuple[float, float] | None:
    """``(angle0, step)`` when beam ``i`` is at ``angle0 + i * step`` (to 1e-9 rad), ``step >
    0``, and the fan spans less than a turn; None otherwise (also for fewer than 2 beams)."""
    nb = len(angles)
    if nb < 2:
        return None
    angle0 = float(angles[0])
    step = (float(angles[-1]) - angle0) / (nb - 1)
    if not (step > 0.0 and (nb - 1) * step < 2 * math.pi - 1e-9):
        return None
    if float(np.max(np.abs(angles - (angle0 + step * np.arange(nb))))) > 1e-9:
        return None
    return angle0, step


class RayCaster:
    """Casts a fixed fan of beams from a pose against discs and segments.

    Args:
        angles: beam angles in the sensor frame [rad], shape (B,).
        max_range_m: rays end here; no hit gives ``inf``.
    """

    def __init__(self, angles: np.ndarray, max_range_m: float) -> None:
        self.angles = np.asarray(angles, dtype=np.float64)
        self.cos = np.cos(self.angles)
        self.sin = np.sin(self.angles)
        self._dirs = np.column_stack([self.cos, self.sin])
        self._cos_col = self.cos[:, None]
        self._sin_col = self.sin[:, None]
        self.max_range_m = float(max_range_m)
        #: Evenly spaced beams, increasing, spanning less than a turn: cast with
        #: :func:`_cast_culled_kernel` (beam ``i`` at ``angle0 + i * step``); else None.
        self.fan: tuple[float, float] | None = _even_fan(self.angles)

    def cast(
        self,
        pose: tuple[float, float, float],
        centres: np.ndarray,
        radii: np.ndarray,
        segments: np.ndarray,
    ) -> np.ndarray:
        """Distances along each beam to the first surface, ``inf`` beyond ``max_range_m``.

        Args:
            pose: sensor pose ``(x, y, yaw)`` in the world.
            centres: (N, 2) disc centres; radii: (N,).
            segments: (M, 4) segments ``x0, y0, x1, y1``.
        Returns:
            (B,) float64 ranges [m], a new array.
        """
        x0, y0, yaw = pose
        out = np.empty(self.angles.shape)
        # float64 arrays of the right shapes as they come (the env's); anything else converted.
        if not (type(centres) is np.ndarray and centres.dtype is _F64 and centres.ndim == 2):
            centres = np.ascontiguousarray(centres, dtype=np.float64).reshape(-1, 2)
        if not (type(radii) is np.ndarray and radii.dtype is _F64 and radii.ndim == 1):
            radii = np.ascontiguousarray(radii, dtype=np.float64).reshape(-1)
        if not (type(segments) is np.ndarray and segments.dtype is _F64 and segments.ndim == 2):
            segments = np.ascontiguousarray(segments, dtype=np.float64).reshape(-1, 4)
        if centres.shape[1] != 2 or segments.shape[1] != 4 or len(radii) != len(centres):
            raise ValueError(
                f"RayCaster.cast needs centres (N, 2), radii (N,) and segments (M, 4); got "
                f"{centres.shape}, {radii.shape} and {segments.shape}"
            )
        if self.fan is None:
            _cast_kernel(
                float(x0), float(y0), math.cos(yaw), math.sin(yaw), self.cos, self.sin,
                centres, radii, segments, self.max_range_m, out,
            )
        else:
            _cast_culled_kernel(
                float(x0), float(y0), math.cos(yaw), math.sin(yaw), self.cos, self.sin,
                *self.fan, centres, radii, segments, self.max_range_m, out,
            )
        return out

    def cast_numpy(
        self,
        pose: tuple[float, float, float],
        centres: np.ndarray,
        radii: np.ndarray,
        segments: np.ndarray,
    ) -> np.ndarray:
        """:meth:`cast` in numpy (the reference its compiled loop is tested against, and the
        caster of the bare pymunk + numpy loop ``eval/bench_env.py`` measures the env against)."""
        x0, y0, yaw = pose
        c, s = math.cos(yaw), math.sin(yaw)
        rmax = self.max_range_m
        cos_b = self._cos_col
        sin_b = self._sin_col
        best = np.full(self.angles.shape, np.inf)
        if len(radii):
            dx = centres[:, 0] - x0
            dy = centres[:, 1] - y0
            cc = dx * dx + dy * dy - radii * radii  # > 0 outside the disc
            # (Far discs are not culled: culling costs more numpy calls than it saves here,
            # and their hits land beyond max range, which the last line turns into inf.)
            if len(cc):
                # Sensor frame; b = distance along each beam to the foot point, (B, N).
                cxy = np.array([c * dx + s * dy, c * dy - s * dx])
                b = self._dirs @ cxy
                q = b * b
                q -= cc
                # Hit iff the line meets the disc (q >= 0) ahead of the sensor (b > 0).
                miss = (q < 0.0) | (b <= 0.0)
                np.abs(q, out=q)
                np.sqrt(q, out=q)
                np.subtract(b, q, out=q)
                q[miss] = np.inf
                # A sensor inside a disc sees it at range 0 (as a real one would: too close).
                inside = cc <= 0.0
                if inside.any():
                    q[:, inside] = 0.0
                np.minimum(best, q.min(axis=1), out=best)
        if len(segments):
            ax = segments[:, 0] - x0
            ay = segments[:, 1] - y0
            ex = segments[:, 2] - segments[:, 0]
            ey = segments[:, 3] - segments[:, 1]
            # Sensor frame: a = start point, e = direction of the segment.
            pax, pay = c * ax + s * ay, c * ay - s * ax
            pex, pey = c * ex + s * ey, c * ey - s * ex
            # Ray t d = a + u e  =>  t = (a x e)/(d x e), u = (a x d)/(d x e).
            denom = cos_b * pey - sin_b * pex  # (B, M)
            a_cross_e = pax * pey - pay * pex
            a_cross_d = pax * sin_b - pay * cos_b
            parallel = np.abs(denom) < 1e-12
            denom[parallel] = 1.0
            inv = 1.0 / denom
            t = a_cross_e * inv
            u = a_cross_d * inv
            t[parallel | (t < 0.0) | (u < 0.0) | (u > 1.0)] = np.inf
            np.minimum(best, t.min(axis=1), out=best)
        best[best > rmax] = np.inf
        return best


@dataclass(frozen=True)
class LidarScan:
    """One scan: REP 117 ranges (B,) float64 [m] and when it was taken [s]; ``observed``, when
    known, the ranges as the observation carries them (``encode_scan`` of ``ranges``, float32,
    made with the scan by the simulator's finishing loop)."""

    ranges: np.ndarray
    t_sample_s: float
    observed: np.ndarray | None = None


class LidarSensor:
    """The LiDAR model: samples at ``rate_hz`` (below the control rate), with latency."""

    def __init__(self, cfg: LidarConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.caster = RayCaster(beam_angles(cfg), cfg.max_range_m)
        self.clock: SampleClock[LidarScan] = SampleClock(cfg.rate_hz, cfg.latency_s)

    def measure(
        self,
        t: float,
        robot_pose: tuple[float, float, float],
        centres: np.ndarray,
        radii: np.ndarray,
        segments: np.ndarray,
    ) -> LidarScan:
        cfg = self.cfg
        pose = (
            compose_pose(robot_pose, cfg.mount_pose_robot)
            if any(cfg.mount_pose_robot)
            else robot_pose
        )
        ranges = self.caster.cast(pose, centres, radii, segments)
        # The draws in this order (noise, then dropouts) whatever the finishing runs on.
        noise = self.rng.standard_normal(ranges.shape) if cfg.range_noise_std_m > 0 else _NO_DRAWS
        drops = self.rng.random(ranges.shape) if cfg.dropout_prob > 0 else _NO_DRAWS
        observed = np.empty(ranges.shape, np.float32)
        _finish_kernel(
            ranges, noise, cfg.range_noise_std_m, drops, cfg.dropout_prob,
            cfg.min_range_m, cfg.max_range_m, observed,
        )
        return LidarScan(ranges, t, observed)

    def update(
        self,
        t: float,
        robot_pose: tuple[float, float, float],
        centres: np.ndarray,
        radii: np.ndarray,
        segments: np.ndarray,
    ) -> None:
        if self.clock.due(t):
            self.clock.push(t, self.measure(t, robot_pose, centres, radii, segments))

    def warm_start(
        self,
        robot_pose: tuple[float, float, float],
        centres: np.ndarray,
        radii: np.ndarray,
        segments: np.ndarray,
    ) -> None:
        t0 = -self.cfg.latency_s
        self.clock.seed_history(t0, self.measure(t0, robot_pose, centres, radii, segments))

    def read(self, t: float) -> tuple[LidarScan | None, float]:
        return self.clock.read(t)
