"""One evaluation loop for every policy: the same seeded episodes, the same metrics."""

from __future__ import annotations

import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_AUDIODRIVER", "dummy")

import gymnasium as gym
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import accompany_gym  # noqa: F401
from accompany_gym.metrics import EpisodeLog, episode_metrics
from agents import make_policy

FIGURES = Path(__file__).resolve().parent / "figures"


@dataclass
class Episode:
    env_id: str
    policy: str
    seed: int
    metrics: dict[str, float]
    log: EpisodeLog
    policy_step_s: list[float] = field(default_factory=list)
    solve_s: list[float] = field(default_factory=list)
    fallbacks: int = 0
    terminated: bool = False


def rollout(
    env_id: str,
    policy_name: str,
    seed: int,
    env_kwargs: dict[str, Any] | None = None,
    policy_kwargs: dict[str, Any] | None = None,
) -> Episode:
    """Runs one episode of ``policy_name`` on ``env_id`` with ``seed``; returns its metrics."""
    env = gym.make(env_id, **(env_kwargs or {}))
    policy = make_policy(policy_name, env, **(policy_kwargs or {}))
    cfg = env.unwrapped.cfg
    obs, info = env.reset(seed=seed)
    policy.reset(seed)
    log = EpisodeLog()
    step_s: list[float] = []
    solve_s: list[float] = []
    terminated = False
    while True:
        t0 = time.perf_counter()
        action, _ = policy.predict(obs)
        step_s.append(time.perf_counter() - t0)
        stats = getattr(policy, "stats", None)
        if stats is not None:
            solve_s.append(stats.solve_time_s)
        obs, _, terminated, truncated, info = env.step(action)
        log.append(info)
        if terminated or truncated:
            break
    env.close()
    m = episode_metrics(log, cfg.formation.rho_d_m, cfg.formation.alpha_d_rad)
    m["policy_ms_mean"] = 1e3 * float(np.mean(step_s))
    m["policy_ms_p99"] = 1e3 * float(np.percentile(step_s, 99))
    fallbacks = int(getattr(getattr(policy, "stats", None), "fallbacks", 0))
    return Episode(env_id, policy_name, seed, m, log, step_s, solve_s, fallbacks, bool(terminated))


def fmt(x: float, nd: int = 3) -> str:
    if x != x:
        return "-"
    if x == float("inf"):
        return "inf"
    return f"{x:.{nd}f}"
