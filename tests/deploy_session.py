"""Helpers for the deployment tests (the session itself lives in accompany_gym.deploy.synthetic)."""

from __future__ import annotations

import math

import numpy as np

from accompany_gym.deploy.bag import ReplaySource
from accompany_gym.deploy.pipeline import ObservationPipeline
from accompany_gym.deploy.runner import DeployRunner, NullActuator, TickResult
from accompany_gym.deploy.safety import SafetyConfig
from accompany_gym.deploy.synthetic import Session

__all__ = ["ConstPolicy", "Session", "assert_command_stream_safe", "first_time", "run_session"]


class ConstPolicy:
    """Always the same normalised action; counts resets. ``action`` may be a callable of the
    observation, for policies that misbehave on cue."""

    def __init__(self, action=(0.5, 0.0)) -> None:
        self.action = action
        self.resets = 0
        self.calls = 0

    def predict(self, obs, state=None, episode_start=None, deterministic=True):
        self.calls += 1
        a = self.action(obs) if callable(self.action) else self.action
        return np.asarray(a, dtype=np.float64), state

    def reset(self, seed=None) -> None:
        self.resets += 1


def run_session(
    session: Session, policy, safety: SafetyConfig | None = None, **runner_kw
) -> tuple[list[TickResult], DeployRunner]:
    cfg = session.env_config()
    pipe = ObservationPipeline(cfg)
    runner = DeployRunner(
        policy,
        [ReplaySource(session.readings())],
        NullActuator(),
        session.ctrl_hz,
        pipe,
        safety or SafetyConfig(),
        **runner_kw,
    )
    return [runner.tick(t) for t in session.ticks()], runner


def assert_command_stream_safe(results: list[TickResult], cfg: SafetyConfig, dt: float) -> None:
    """Finite, within the limits, and never changing faster than the ramps allow."""
    prev_v = prev_w = 0.0
    for r in results:
        v, w = r.safe.v_mps, r.safe.w_radps
        assert math.isfinite(v) and math.isfinite(w), r
        assert -cfg.max_reverse_speed_mps - 1e-12 <= v <= cfg.max_speed_mps + 1e-12, r
        assert abs(w) <= cfg.max_turn_rate_radps + 1e-12, r
        assert abs(v - prev_v) <= max(cfg.stop_decel_mps2, cfg.max_accel_mps2) * dt + 1e-9, r
        assert (
            abs(w - prev_w)
            <= max(cfg.stop_angular_decel_radps2, cfg.max_angular_accel_radps2) * dt + 1e-9
        ), r
        prev_v, prev_w = v, w


def first_time(results: list[TickResult], pred, after: float = -math.inf) -> float:
    for r in results:
        if r.t_s >= after and pred(r):
            return r.t_s
    return math.inf
