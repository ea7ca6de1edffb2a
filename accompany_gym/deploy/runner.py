"""The run loop: sources -> observation -> policy -> safety layer -> actuator, at a fixed rate.

A plain loop, not a gym.Env. Every tick:

1. poll every source for readings that arrived (each stamped on the steady clock);
2. the :class:`~accompany_gym.deploy.pipeline.ObservationPipeline` turns them into the env's
   observation (when a wall clock jumped, the policy is reset so its filters re-baseline);
3. the policy's ``predict`` runs under a time budget; it raising, returning NaN/inf or
   overrunning the budget is a fault (the safety layer latches a stop);
4. the normalised action becomes SI units with the robot's limits (the env's convention);
5. the :class:`~accompany_gym.deploy.safety.SafetyLayer` filters it; the actuator gets the
   result; the tick is logged.

``clock`` is the steady clock the watchdogs use (``time.monotonic``); a replay passes the
recorded times to :meth:`DeployRunner.tick` instead.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from accompany_gym.deploy.log import TickLog
from accompany_gym.deploy.pipeline import ObservationPipeline, Reading
from accompany_gym.deploy.safety import SafeCommand, SafetyConfig, SafetyLayer
from accompany_gym.policy import Policy


class Source(Protocol):
    def poll(self, now_s: float) -> Sequence[Reading]:
        """Readings that arrived since the last call (arrival times on the steady clock)."""
        ...


class Actuator(Protocol):
    def send(self, v_mps: float, w_radps: float) -> None: ...


class NullActuator:
    """Records commands instead of moving anything (tests, shadow mode)."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, float]] = []

    def send(self, v_mps: float, w_radps: float) -> None:
        self.commands.append((v_mps, w_radps))


@dataclass(frozen=True)
class TickResult:
    t_s: float
    observation: dict[str, np.ndarray] | None
    raw: tuple[float, float] | None
    safe: SafeCommand
    policy_s: float
    fault: str | None


class DeployRunner:
    """Runs ``policy`` on the robot (see the module docstring).

    Args:
        policy: anything with the Policy protocol (``predict`` + ``reset``).
        sources: objects with ``poll(now_s)`` returning readings.
        actuator: gets ``send(v_mps, w_radps)`` every tick.
        rate_hz: the loop rate; must match the control period the policy was built for.
        pipeline: the observation pipeline (its env config gives the robot limits).
        safety: the safety settings (or a built layer).
        log: a :class:`TickLog` (or None).
        enforce_budget: a policy slower than ``safety.policy_budget_s`` is a fault (turn off
            only for offline shadow runs on a slow machine; overruns are still counted).
    """

    def __init__(
        self,
        policy: Policy,
        sources: Sequence[Source],
        actuator: Actuator,
        rate_hz: float,
        pipeline: ObservationPipeline,
        safety: SafetyConfig | SafetyLayer | None = None,
        log: TickLog | None = None,
        clock: Callable[[], float] = time.monotonic,
        enforce_budget: bool = True,
    ) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be > 0, got {rate_hz!r}")
        ctrl_dt = pipeline.env_cfg.ctrl_dt_s
        if abs(1.0 / rate_hz - ctrl_dt) > 1e-6:
            raise ValueError(
                f"rate_hz {rate_hz} does not match the policy's control period {ctrl_dt:.5f} s "
                f"({1 / ctrl_dt:.2f} Hz): run at that rate or retrain with ctrl_dt_s = 1/{rate_hz}"
            )
        for name in ("predict", "reset"):
            if not callable(getattr(policy, name, None)):
                raise TypeError(f"the policy has no {name}(): it must follow agents.base.Policy")
        self.policy = policy
        self.sources = list(sources)
        self.actuator = actuator
        self.period_s = 1.0 / rate_hz
        self.pipeline = pipeline
        robot = pipeline.env_cfg.robot
        self.max_speed_mps = robot.max_speed_mps
        self.max_turn_rate_radps = robot.max_turn_rate_radps
        if isinstance(safety, SafetyLayer):
            self.safety = safety
        else:
            self.safety = SafetyLayer(
                safety or SafetyConfig(), pipeline.env_cfg.lidar, self.period_s, robot.radius_m
            )
        self.log = log
        self.clock = clock
        self.enforce_budget = enforce_budget
        self.ticks = 0
        self.overruns = 0
        self.policy_resets = 0
        self._episode_start = True

    # ------------------------------------------------------------------ one tick

    def _call_policy(
        self, obs: dict[str, np.ndarray]
    ) -> tuple[tuple[float, float] | None, float, str | None]:
        t0 = time.perf_counter()
        try:
            action, _ = self.policy.predict(
                obs, None, np.array([self._episode_start]), deterministic=True
            )
        except Exception as exc:  # any policy failure is a fault, never a crash
            return None, time.perf_counter() - t0, f"policy raised {type(exc).__name__}: {exc}"
        dt = time.perf_counter() - t0
        self._episode_start = False
        try:
            a = np.asarray(action, dtype=np.float64).reshape(-1)
        except (TypeError, ValueError):
            return None, dt, f"policy returned {action!r}, not 2 numbers"
        if a.shape != (2,) or not np.isfinite(a).all():
            return None, dt, f"policy returned {a.tolist()!r}: not 2 finite numbers"
        if dt > self.safety.cfg.policy_budget_s:
            self.overruns += 1
            if self.enforce_budget:
                return (
                    None,
                    dt,
                    f"policy took {dt * 1e3:.1f} ms > budget {self.safety.cfg.policy_budget_s * 1e3:.1f} ms",
                )
        a = np.clip(a, -1.0, 1.0)
        return (float(a[0]) * self.max_speed_mps, float(a[1]) * self.max_turn_rate_radps), dt, None

    def tick(self, now_s: float | None = None) -> TickResult:
        """One control step at ``now_s`` (default: the clock)."""
        now = self.clock() if now_s is None else now_s
        inputs: list[Reading] = []
        fault = None
        for src in self.sources:
            try:
                inputs.extend(src.poll(now))
            except Exception as exc:
                fault = f"source {type(src).__name__} failed: {type(exc).__name__}: {exc}"
        pipe = self.pipeline
        for r in inputs:
            try:
                pipe.push(r)
            except ValueError as exc:  # a refused layout: stop, latched, with the reason
                fault = f"input refused: {exc}"
        if pipe.rebaselined:
            pipe.rebaselined = False
            self.policy.reset()
            self.policy_resets += 1
            self._episode_start = True
        obs = None
        raw = None
        policy_s = 0.0
        if pipe.ready:
            obs = pipe.observation(now)
            raw, policy_s, pfault = self._call_policy(obs)
            fault = fault or pfault
        else:
            raw = (0.0, 0.0)  # waiting for the first scan and odometry: hold still
        health = pipe.health(now)
        safe = self.safety.filter(
            raw, health, None if obs is None else obs["lidar_ranges"], now, fault
        )
        self.actuator.send(safe.v_mps, safe.w_radps)
        self.ticks += 1
        if self.log is not None:
            self.log.tick(
                {
                    "t_s": now,
                    "inputs": inputs,
                    "obs": obs,
                    "raw": raw,
                    "cmd": (safe.v_mps, safe.w_radps),
                    "state": safe.state,
                    "reasons": list(safe.reasons),
                    "policy_s": policy_s,
                    "fault": fault,
                }
            )
        return TickResult(now, obs, raw, safe, policy_s, fault)

    # ------------------------------------------------------------------ the loop

    def start(
        self, timeout_s: float | None = None, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        """Waits for the first scan and odometry (checking the scan layout), sending zero
        commands meanwhile, then warms the policy up (one untimed call) and resets it.

        Raises TimeoutError (naming the silent inputs) or ScanLayoutError.
        """
        timeout = self.safety.cfg.startup_timeout_s if timeout_s is None else timeout_s
        t0 = self.clock()
        pipe = self.pipeline
        while not pipe.ready:
            now = self.clock()
            for src in self.sources:
                for r in src.poll(now):
                    pipe.push(r)  # a layout mismatch raises here, before any motion
            self.actuator.send(0.0, 0.0)
            if pipe.ready:
                break
            if now - t0 > timeout:
                missing = [
                    n
                    for n, ok in (
                        ("LiDAR scan", pipe.scan_obs is not None),
                        ("odometry", pipe.odom_arrival_s > -math.inf),
                    )
                    if not ok
                ]
                raise TimeoutError(
                    f"no {' and no '.join(missing)} after {timeout:.1f} s: check the drivers and "
                    "the topic names in the deploy config"
                )
            sleep(self.period_s)
        self.policy.predict(
            pipe.observation(self.clock()), None, np.array([True]), deterministic=True
        )
        self.policy.reset()
        self._episode_start = True

    def run(
        self,
        duration_s: float | None = None,
        max_ticks: int | None = None,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        """Ticks at the rate until ``duration_s`` / ``max_ticks`` or Ctrl-C; sends zero at the end."""
        t_start = self.clock()
        next_t = t_start
        try:
            while True:
                if max_ticks is not None and self.ticks >= max_ticks:
                    break
                if duration_s is not None and self.clock() - t_start >= duration_s:
                    break
                self.tick()
                next_t += self.period_s
                delay = next_t - self.clock()
                if delay > 0:
                    sleep(delay)
                else:
                    next_t = self.clock()  # late: do not try to catch up with a burst
        except KeyboardInterrupt:
            pass
        finally:
            self.actuator.send(0.0, 0.0)
            if self.log is not None:
                self.log.close()
