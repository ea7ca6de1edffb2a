"""Helpers for the deployment tests (the session itself lives in accompany_gym.deploy.synthetic)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from accompany_gym.deploy.bag import ReplaySource
from accompany_gym.deploy.pipeline import ObservationPipeline
from accompany_gym.deploy.runner import DeployRunner, NullActuator, TickResult
from accompany_gym.deploy.safety import SafetyConfig
from accompany_gym.deploy.synthetic import Session

__all__ = [
    "ConstPolicy",
    "LiveSource",
    "Session",
    "TimedActuator",
    "assert_command_stream_safe",
    "first_time",
    "run_live",
    "run_session",
]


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
    # A replayed session runs the policy without its wall-clock deadline unless a test asks
    # for it: on a loaded machine one late thread switch would latch a fault and change the
    # whole session. The deadline has its own tests (enforce_budget=True).
    runner_kw.setdefault("enforce_budget", False)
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


class LiveSource:
    """A session's readings delivered on the real steady clock: polled at ``now``, it returns
    the readings whose session arrival time has passed since :meth:`begin`, stamped with
    their true arrival on the loop's clock. ``fault(t, reading)`` (t: session time) may change
    or drop (None) a reading."""

    def __init__(self, session: Session, kinds=None, fault=None) -> None:
        self.items = [
            (t, r) for t, r in session.readings() if kinds is None or isinstance(r, kinds)
        ]
        self.fault = fault
        self.t0 = None
        self.k = 0

    def begin(self, t0: float) -> None:
        self.t0 = t0

    def poll(self, now_s: float):
        out = []
        while self.k < len(self.items) and self.t0 + self.items[self.k][0] <= now_s:
            t, r = self.items[self.k]
            self.k += 1
            r = dataclasses.replace(r, arrival_s=self.t0 + t)
            if self.fault is not None:
                r = self.fault(t, r)
            if r is not None:
                out.append(r)
        return out


class TimedActuator:
    """Records (steady time, v, w) of every command sent."""

    def __init__(self) -> None:
        self.sent: list[tuple[float, float, float]] = []

    def send(self, v_mps: float, w_radps: float) -> None:
        self.sent.append((time.monotonic(), v_mps, w_radps))


def run_live(session: Session, policy, sources, duration_s: float, safety=None):
    """Runs the real loop (time.monotonic, real sleeps) for ``duration_s``: the actuator's
    record, the runner, and the start time on the steady clock."""
    cfg = session.env_config()
    actuator = TimedActuator()
    runner = DeployRunner(
        policy, sources, actuator, session.ctrl_hz, ObservationPipeline(cfg),
        safety or SafetyConfig(),
    )
    t0 = time.monotonic()
    for s in sources:
        s.begin(t0)
    runner.start(timeout_s=2.0)
    runner.run(duration_s=duration_s)
    return actuator.sent, runner, t0
