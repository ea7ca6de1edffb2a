"""A real LaserScan -> the policy's beam layout, or a clear refusal.

The policy was trained on ``LidarConfig``'s beams: ``num_beams`` beams from ``angle_min_rad``
over ``fov_rad``. A scan with exactly that layout is used as is. Otherwise, when the scan
covers the policy's field of view at the same or a finer angular resolution, each policy beam
takes the *nearest* return among the scan beams inside its angular bin (a conservative
resampling: an obstacle seen by any fine beam is kept). REP 117 values combine as
``numpy.fmin`` does: a finite range or ``-inf`` (too close) beats ``+inf`` (no return), which
beats ``NaN`` (invalid). Ranges below the scan's ``range_min`` read ``-inf`` and above its
``range_max`` read ``+inf`` first, as REP 117 asks of drivers. A scan that cannot fill every
policy beam (a narrower FOV, a coarser resolution) raises :class:`ScanLayoutError` at the
first scan, with both layouts in the message; a scan whose layout changes later is refused the
same way.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from accompany_gym.config import LidarConfig
from accompany_gym.config_base import ConfigBase, ConfigError
from accompany_gym.deploy.messages import ScanMsg
from accompany_gym.observation import encode_scan

_TOL_RAD = 1e-6


class ScanLayoutError(ValueError):
    """The scanner's beam layout cannot be matched to the policy's."""


@dataclass(frozen=True)
class DeployLidarConfig(ConfigBase):
    """How the real scanner sits relative to the scanner frame the policy was trained with."""

    #: Yaw of the real scanner in the policy's scanner frame [rad] (added to beam angles).
    yaw_offset_rad: float = 0.0
    #: Mounted upside down: beam angles run clockwise.
    upside_down: bool = False
    #: Latency used when the source has no sample stamp in the receiver's clock [s].
    latency_s: float = 0.0
    #: A scan with more invalid (NaN) beams than this share is a sensor fault, like no scan.
    max_invalid_fraction: float = 0.5

    def __post_init__(self) -> None:
        if not 0.0 <= self.max_invalid_fraction < 1.0:
            raise ConfigError(
                "DeployLidarConfig.max_invalid_fraction must be in [0, 1), got "
                f"{self.max_invalid_fraction!r}"
            )


def scan_fault(scan: ScanMsg, max_invalid_fraction: float = 0.5) -> str | None:
    """Why a raw scan cannot be trusted, or None. A scan that returns nothing valid must never
    read as free space: impossible ``range_min``/``range_max``, more NaN (invalid) beams than
    ``max_invalid_fraction``, or not a single return (no range inside the scanner's limits and
    nothing "too close"; beside a person there is always one)."""
    lo, hi = scan.range_min_m, scan.range_max_m
    if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo < hi):
        return f"impossible range limits range_min {lo!r} m, range_max {hi!r} m"
    r = np.asarray(scan.ranges, dtype=np.float64)
    if r.size == 0:
        return "an empty scan"
    invalid = float(np.isnan(r).mean())
    if invalid > max_invalid_fraction:
        return f"{100 * invalid:.0f} % of the beams are invalid (NaN)"
    with np.errstate(invalid="ignore"):
        returns = np.count_nonzero(((r >= lo) & (r <= hi)) | (r == -np.inf))
    if returns == 0:
        return "not a single return in the scan (all beams no-return or invalid)"
    return None


class ScanAdapter:
    """Maps scans onto the policy's layout; :meth:`adapt` returns observation ranges."""

    def __init__(self, policy_lidar: LidarConfig, cfg: DeployLidarConfig | None = None) -> None:
        self.lidar = policy_lidar
        self.cfg = cfg or DeployLidarConfig()
        self._key: tuple[int, float, float] | None = None
        self._order: np.ndarray | None = None
        self._starts: np.ndarray | None = None
        self.identity = False

    def describe(self) -> str:
        c = self.lidar
        return (
            f"{c.num_beams} beams from {c.angle_min_rad:.4f} rad over {c.fov_rad:.4f} rad "
            f"(increment {c.fov_rad / c.num_beams:.5f} rad)"
        )

    def check(self, scan: ScanMsg) -> None:
        """Builds (or re-checks) the beam mapping for this scan's layout; raises on mismatch."""
        n = int(np.asarray(scan.ranges).shape[0]) if np.ndim(scan.ranges) == 1 else -1
        if n < 1:
            raise ScanLayoutError(
                f"a LaserScan needs a 1-D ranges array, got shape {np.shape(scan.ranges)}"
            )
        key = (n, float(scan.angle_min_rad), float(scan.angle_increment_rad))
        if key == self._key:
            return
        if self._key is not None:
            raise ScanLayoutError(
                f"the scan layout changed while running: was {self._key[0]} beams from "
                f"{self._key[1]:.4f} rad step {self._key[2]:.5f}, now {n} from {key[1]:.4f} step "
                f"{key[2]:.5f}; restart with the new layout"
            )
        self._build(n, key[1], key[2])
        self._key = key

    def _build(self, n: int, angle_min: float, inc: float) -> None:
        c = self.lidar
        b = c.num_beams
        step = c.fov_rad / b
        if not (math.isfinite(angle_min) and math.isfinite(inc)) or inc == 0.0:
            raise ScanLayoutError(f"scan angle_min {angle_min} / angle_increment {inc} unusable")
        sign = -1.0 if self.cfg.upside_down else 1.0
        angles = sign * (angle_min + inc * np.arange(n)) + self.cfg.yaw_offset_rad
        same = (
            n == b
            and not self.cfg.upside_down
            and abs(self.cfg.yaw_offset_rad) < _TOL_RAD
            and abs(angle_min - c.angle_min_rad) < _TOL_RAD
            and abs(inc - step) < _TOL_RAD
        )
        self.identity = same
        if same:
            return
        full = abs(c.fov_rad - 2 * math.pi) < 1e-9
        rel = np.mod(angles - c.angle_min_rad + 0.5 * step, 2 * math.pi)  # bin edges at 0
        idx = np.floor(rel / step).astype(np.int64)
        if full:
            idx %= b
        inside = idx < b
        counts = np.bincount(idx[inside], minlength=b)
        if (counts == 0).any():
            empty = int((counts == 0).sum())
            raise ScanLayoutError(
                f"the scan ({n} beams from {angle_min:.4f} rad, increment {inc:.5f} rad) cannot "
                f"fill the policy's layout ({self.describe()}): {empty} policy beams get no scan "
                "beam (the scan is narrower or coarser). Use a scanner setting that covers the "
                "policy's field of view at least as finely, or train with this scanner's layout "
                "(lidar.num_beams / fov_rad / angle_min_rad)"
            )
        src = np.nonzero(inside)[0]
        order = src[np.argsort(idx[src], kind="stable")]
        self._order = order
        self._starts = np.searchsorted(idx[order], np.arange(b))

    def adapt(self, scan: ScanMsg) -> np.ndarray:
        """Observation ranges (float32, (num_beams,)) for one scan."""
        self.check(scan)
        r = np.asarray(scan.ranges, dtype=np.float64)
        with np.errstate(invalid="ignore"):
            r = np.where(r < scan.range_min_m, -np.inf, r)
            r = np.where(r > scan.range_max_m, np.inf, r)
        if not self.identity:
            assert self._order is not None and self._starts is not None
            r = np.fmin.reduceat(r[self._order], self._starts)
        return encode_scan(r, self.lidar.max_range_m)
