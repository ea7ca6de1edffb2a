"""The map's walls, for questions about the way rather than for sensing: how wide it is across
the person's heading, and whether the formation's slot is clear of every wall.

Plain numpy over the walls, precomputed once per episode (the LiDAR's ray caster answers the
same question for a whole scan; these two rays are cheaper on their own).
"""

from __future__ import annotations

import math

import numpy as np


class Walls:
    """Wall segments ``(N, 4)`` as ``x0, y0, x1, y1`` [m]."""

    def __init__(self, segments: np.ndarray) -> None:
        seg = np.asarray(segments, dtype=np.float64).reshape(-1, 4)
        self.segments = seg
        self._a = seg[:, :2].copy()
        self._e = seg[:, 2:] - seg[:, :2]
        self._len2 = np.maximum(np.einsum("ij,ij->i", self._e, self._e), 1e-12)

    def __len__(self) -> int:
        return len(self.segments)

    def across(self, x: float, y: float, heading_rad: float, max_m: float) -> tuple[float, float]:
        """Distances [m] from (x, y) to the first wall to the left and to the right of
        ``heading_rad`` (perpendicular rays), each at most ``max_m``."""
        if not len(self):
            return max_m, max_m
        dx, dy = -math.sin(heading_rad), math.cos(heading_rad)  # the left ray
        ax = self._a[:, 0] - x
        ay = self._a[:, 1] - y
        ex, ey = self._e[:, 0], self._e[:, 1]
        den = dx * ey - dy * ex  # cross(d, e)
        ok = np.abs(den) > 1e-12
        den = np.where(ok, den, 1.0)
        s = (ax * ey - ay * ex) / den  # along the ray (negative: to the right)
        u = (ax * dy - ay * dx) / den  # along the wall
        hit = ok & (u >= 0.0) & (u <= 1.0)
        left = s[hit & (s >= 0.0)]
        right = -s[hit & (s <= 0.0)]
        return (
            min(float(left.min()), max_m) if len(left) else max_m,
            min(float(right.min()), max_m) if len(right) else max_m,
        )

    def clear(self, a: tuple[float, float], b: tuple[float, float], clearance_m: float) -> bool:
        """Point ``b`` is at least ``clearance_m`` from every wall, and the segment a -> b
        crosses none."""
        if not len(self):
            return True
        bx, by = b
        wx = bx - self._a[:, 0]
        wy = by - self._a[:, 1]
        ex, ey = self._e[:, 0], self._e[:, 1]
        t = np.minimum(np.maximum((wx * ex + wy * ey) / self._len2, 0.0), 1.0)
        gx, gy = wx - t * ex, wy - t * ey
        if float((gx * gx + gy * gy).min()) < clearance_m * clearance_m:
            return False
        ax, ay = a
        # a and b on opposite sides of a wall's line, and its ends on opposite sides of a-b.
        s_a = ex * (ay - self._a[:, 1]) - ey * (ax - self._a[:, 0])
        s_b = ex * wy - ey * wx
        fx, fy = bx - ax, by - ay
        s_0 = fx * (self._a[:, 1] - ay) - fy * (self._a[:, 0] - ax)
        s_1 = fx * (self._a[:, 1] + ey - ay) - fy * (self._a[:, 0] + ex - ax)
        return not bool(np.any((s_a * s_b <= 0.0) & (s_0 * s_1 <= 0.0)))
