"""Drawing the world: ``rgb_array`` frames and a ``human`` window (pygame, imported lazily).

The view follows the pair; it shows obstacles, the person and the robot with their headings,
the LiDAR returns of the newest scan, the desired position of the robot's controlled point,
the line joining person and robot (as in the paper's Figs. 4-5) and both trails.
"""

from __future__ import annotations

import math
import os
from collections import deque
from typing import Any

import numpy as np

from accompany_gym.interaction import controlled_point, robot_pose_from_zeta
from accompany_gym.sensors.lidar import beam_angles

WIDTH = HEIGHT = 640
PX_PER_M = 48.0
TRAIL = 1800


def _pygame() -> Any:
    try:
        os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")
        import pygame
    except ImportError as exc:  # pragma: no cover - depends on the install
        raise ImportError(
            "rendering needs pygame: pip install 'accompany-gym[render]' (or pip install pygame)"
        ) from exc
    return pygame


class Renderer:
    def __init__(self, mode: str, fps: int) -> None:
        pg = _pygame()
        self.pg = pg
        self.mode = mode
        self.fps = fps
        if mode == "rgb_array":
            os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
        os.environ.setdefault("SDL_AUDIODRIVER", "dummy")
        pg.font.init()
        self.surface = pg.Surface((WIDTH, HEIGHT))
        self.window = None
        self.clock = None
        if mode == "human":
            pg.display.init()
            self.window = pg.display.set_mode((WIDTH, HEIGHT))
            pg.display.set_caption("accompany-gym")
            self.clock = pg.time.Clock()
        self.trail_person: deque[tuple[float, float]] = deque(maxlen=TRAIL)
        self.trail_robot: deque[tuple[float, float]] = deque(maxlen=TRAIL)
        self.links: deque[tuple[tuple[float, float], tuple[float, float]]] = deque(
            maxlen=TRAIL // 60
        )
        self._episode: int | None = None
        self.font = pg.font.Font(None, 20)

    def draw(self, env: Any) -> np.ndarray | None:
        pg = self.pg
        world = env.world
        if self._episode != id(world):
            self._episode = id(world)
            self.trail_person.clear()
            self.trail_robot.clear()
            self.links.clear()
        person = world.person
        rx, ry, ryaw = world.robot_pose()
        self.trail_person.append((person.x, person.y))
        self.trail_robot.append((rx, ry))
        if len(self.trail_person) % 60 == 1:  # every 2 s: a person-robot link, as in Figs. 4-5
            self.links.append(((person.x, person.y), (rx, ry)))
        # The view fits both trails (the last 20 s) and zooms out no further than it must.
        pts = np.array(list(self.trail_person) + list(self.trail_robot))
        lo, hi = pts.min(axis=0) - 1.5, pts.max(axis=0) + 1.5
        cx, cy = 0.5 * (lo + hi)
        scale = min(PX_PER_M, WIDTH / float(hi[0] - lo[0]), HEIGHT / float(hi[1] - lo[1]))

        def px(x: float, y: float) -> tuple[int, int]:
            return int(WIDTH / 2 + (x - cx) * scale), int(HEIGHT / 2 - (y - cy) * scale)

        s = self.surface
        s.fill((250, 250, 247))
        # Grid every metre.
        half = 0.5 * WIDTH / scale + 1
        for k in range(-int(half), int(half) + 1):
            gx = math.floor(cx) + k
            gy = math.floor(cy) + k
            pg.draw.line(s, (232, 232, 228), px(gx, cy - half), px(gx, cy + half))
            pg.draw.line(s, (232, 232, 228), px(cx - half, gy), px(cx + half, gy))
        obs = world.obstacles
        for (ox, oy), r in zip(obs.centres, obs.radii):
            pg.draw.circle(s, (150, 150, 150), px(ox, oy), max(1, int(r * scale)))
        for poly in obs.boxes:
            pg.draw.polygon(s, (150, 150, 150), [px(*p) for p in poly])
        for seg in obs.wall_segments:
            pg.draw.line(s, (90, 90, 90), px(seg[0], seg[1]), px(seg[2], seg[3]), 3)
        # Trails and person-robot links.
        for a, b in self.links:
            pg.draw.line(s, (120, 200, 120), px(*a), px(*b), 1)
        if len(self.trail_person) > 1:
            pg.draw.lines(s, (230, 150, 150), False, [px(*p) for p in self.trail_person], 2)
            pg.draw.lines(s, (150, 170, 230), False, [px(*p) for p in self.trail_robot], 2)
        # LiDAR returns of the newest scan.
        scan = env.lidar.clock.latest
        if scan is not None:
            ang = beam_angles(env.cfg.lidar) + ryaw
            hit = np.isfinite(scan.ranges)
            for a, r in zip(ang[hit], scan.ranges[hit]):
                end = px(rx + r * math.cos(a), ry + r * math.sin(a))
                pg.draw.line(s, (255, 215, 200), px(rx, ry), end, 1)
                pg.draw.circle(s, (220, 60, 30), end, 2)
        # Desired robot position (the slot) and the person-robot line.
        state = env.state  # the last step's StepState
        zd = state.zeta_desired
        d = env.cfg.robot.control_point_offset_m
        slot = robot_pose_from_zeta(person.pose, zd, d)
        sx, sy = controlled_point(*slot, d)
        p_s = px(sx, sy)
        pg.draw.line(s, (40, 160, 60), (p_s[0] - 6, p_s[1] - 6), (p_s[0] + 6, p_s[1] + 6), 2)
        pg.draw.line(s, (40, 160, 60), (p_s[0] - 6, p_s[1] + 6), (p_s[0] + 6, p_s[1] - 6), 2)
        pcx, pcy = controlled_point(rx, ry, ryaw, d)
        pg.draw.line(s, (60, 160, 80), px(person.x, person.y), px(pcx, pcy), 1)
        # Bodies with headings.
        for bx, by, byaw, r, col in (
            (person.x, person.y, person.yaw, env.cfg.person.radius_m, (200, 40, 40)),
            (rx, ry, ryaw, env.cfg.robot.radius_m, (40, 70, 200)),
        ):
            pg.draw.circle(s, col, px(bx, by), max(2, int(r * scale)))
            tip = px(bx + 1.6 * r * math.cos(byaw), by + 1.6 * r * math.sin(byaw))
            pg.draw.line(s, (20, 20, 20), px(bx, by), tip, 3)
        z = state.zeta
        text = (
            f"t={env.t:5.1f}s  rho={z[0]:.2f}m  alpha={z[1]:+.2f}  beta={z[2]:+.2f}  "
            f"v_h={person.v:.2f}m/s"
        )
        s.blit(self.font.render(text, True, (20, 20, 20)), (8, 8))
        if self.mode == "human":
            assert self.window is not None and self.clock is not None
            self.window.blit(s, (0, 0))
            pg.event.pump()
            pg.display.flip()
            self.clock.tick(self.fps)
            return None
        return np.transpose(pg.surfarray.array3d(s), (1, 0, 2)).copy()

    def close(self) -> None:
        if self.window is not None:
            self.pg.display.quit()
            self.window = None
