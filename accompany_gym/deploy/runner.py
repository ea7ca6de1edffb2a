"""The run loop: sources -> observation -> policy -> safety layer -> actuator, at a fixed rate.

A plain loop, not a gym.Env. Every tick:

1. poll every source for readings that arrived (each stamped on the steady clock; a reading
   that arrived in the future, with a non-finite time, sampled in the future beyond
   ``safety.max_clock_skew_s`` or longer ago than ``safety.max_input_latency_s`` is refused,
   so a driver whose clock lies, or a burst of queued old messages, reads as silent and its
   watchdog stops the robot; a source that returns something that is not a reading, or
   raises, latches a fault);
2. the :class:`~accompany_gym.deploy.pipeline.ObservationPipeline` turns them into the env's
   observation (when a wall clock jumped, the policy is reset so its filters re-baseline);
3. the policy's ``predict`` runs under a deadline (``safety.policy_budget_s``) in a worker
   thread: when it has not answered by then, the tick goes on without it, a fault is latched
   and the safety layer ramps the wheels down while the call hangs; it raising or returning
   NaN/inf is a fault too;
4. the normalised action becomes SI units with the robot's limits (the env's convention);
5. the :class:`~accompany_gym.deploy.safety.SafetyLayer` filters it; the actuator gets the
   result (an actuator that raises latches a fault; the next ticks keep sending the ramp);
   the tick is logged.

Every way out of :meth:`DeployRunner.run` (its duration, Ctrl-C, an error) ramps the command
down at the stop deceleration before it returns; it never steps to zero.

``clock`` is the steady clock the watchdogs use (``time.monotonic``); a replay passes the
recorded times to :meth:`DeployRunner.tick` instead.
"""

from __future__ import annotations

import gc
import math
import queue
import threading
import time
from collections.abc import Callable, Sequence
from concurrent.futures import Future
from concurrent.futures import TimeoutError as FutureTimeout
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from accompany_gym.deploy.log import TickLog
from accompany_gym.deploy.messages import EmtmPacket, ScanMsg, TwistMsg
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


class _DaemonWorker:
    """One daemon thread running the calls given to it in turn, each answered through a
    ``Future``. A call hung past its deadline is abandoned: neither the loop nor the
    interpreter's exit waits for it (a ``ThreadPoolExecutor``'s worker is joined at exit, so
    a policy hung for good kept the deploy process from ever ending)."""

    def __init__(self, name: str) -> None:
        self._calls: queue.SimpleQueue[Any] = queue.SimpleQueue()
        threading.Thread(target=self._serve, name=name, daemon=True).start()

    def _serve(self) -> None:
        while (item := self._calls.get()) is not None:
            future, fn, args = item
            if future.set_running_or_notify_cancel():
                try:
                    future.set_result(fn(*args))
                except BaseException as exc:  # the caller's result() raises it
                    future.set_exception(exc)

    def submit(self, fn: Callable[..., Any], *args: Any) -> Future[Any]:
        future: Future[Any] = Future()
        self._calls.put((future, fn, args))
        return future

    def shutdown(self) -> None:
        """The thread ends after the call it runs (if any); calls not begun are dropped."""
        self._calls.put(None)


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
        enforce_budget: run the policy under its deadline ``safety.policy_budget_s`` in a
            worker thread (turn off only for offline shadow runs: the policy is then called
            inline and overruns are only counted).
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
        self.refused: list[tuple[float, str]] = []  # readings refused by the runner, and why
        self.actuator_failures = 0
        self._worker: _DaemonWorker | None = None
        self._pending: Future[Any] | None = None  # a policy call past its deadline
        self.policy_resets = 0
        self._episode_start = True

    # ------------------------------------------------------------------ one tick

    def _call_policy(
        self, obs: dict[str, np.ndarray]
    ) -> tuple[tuple[float, float] | None, float, str | None]:
        budget = self.safety.cfg.policy_budget_s
        start = np.array([self._episode_start])
        t0 = time.perf_counter()
        if self.enforce_budget:
            if self._pending is not None:
                if not self._pending.done():
                    return None, 0.0, "the policy is still running a call past its deadline"
                self._pending = None  # it came back late: its answer is stale, dropped
            if self._worker is None:
                self._worker = _DaemonWorker("policy")
            future = self._worker.submit(self.policy.predict, obs, None, start, True)
            try:
                action, _ = future.result(timeout=budget)
            except FutureTimeout:
                self._pending = future
                self.overruns += 1
                return None, time.perf_counter() - t0, (
                    f"policy did not answer within its {budget * 1e3:.1f} ms deadline"
                )
            except Exception as exc:  # any policy failure is a fault, never a crash
                return None, time.perf_counter() - t0, f"policy raised {type(exc).__name__}: {exc}"
        else:
            try:
                action, _ = self.policy.predict(obs, None, start, deterministic=True)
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
        if dt > budget:
            self.overruns += 1
            if self.enforce_budget:
                return None, dt, f"policy took {dt * 1e3:.1f} ms > budget {budget * 1e3:.1f} ms"
        a = np.clip(a, -1.0, 1.0)
        return (float(a[0]) * self.max_speed_mps, float(a[1]) * self.max_turn_rate_radps), dt, None

    def _poll(self, now: float) -> tuple[list[Reading], str | None]:
        """Every source's new readings, checked: a reading stamped in the future or with a
        non-finite time is refused (and remembered in :attr:`refused`); anything that is not
        a reading, or a source that raises, is a fault."""
        inputs: list[Reading] = []
        fault = None
        for src in self.sources:
            try:
                got = list(src.poll(now))
            except Exception as exc:
                fault = fault or f"source {type(src).__name__} failed: {type(exc).__name__}: {exc}"
                continue
            for r in got:
                if not isinstance(r, (EmtmPacket, ScanMsg, TwistMsg)):
                    fault = fault or (
                        f"source {type(src).__name__} returned a {type(r).__name__}, not a reading"
                    )
                    continue
                try:
                    t = float(r.arrival_s)  # numpy scalars too; None or text is no time
                except (TypeError, ValueError):
                    t = math.nan
                if not (math.isfinite(t) and t <= now + 1e-6):
                    why = (
                        f"{type(r).__name__} stamped {r.arrival_s!r}, "
                        f"{'not a finite time' if not math.isfinite(t) else 'in the future'} "
                        f"(the loop's steady clock reads {now:.6f}): refused"
                    )
                    self.refused.append((now, why))
                    continue
                why_late = self._latency_refusal(r)
                if why_late is not None:
                    self.refused.append((now, why_late))
                    continue
                inputs.append(r)
        return inputs, fault

    def _latency_refusal(self, r: Reading) -> str | None:
        """Why a reading's sample time is refused: sampled too long before it arrived (a
        late burst) or stamped in the future beyond the allowed clock skew; None if fine."""
        if isinstance(r, TwistMsg):
            return None
        try:
            lat = float(r.latency_s)
        except (TypeError, ValueError):
            lat = math.nan
        c = self.safety.cfg
        if math.isfinite(lat) and -c.max_clock_skew_s <= lat <= c.max_input_latency_s:
            return None
        if not math.isfinite(lat):
            what = f"with latency {r.latency_s!r}, not a finite time"
        elif lat < 0:
            what = (
                f"sampled {-lat:.3f} s in the future (more than max_clock_skew_s "
                f"{c.max_clock_skew_s} s: check the driver's clock)"
            )
        else:
            what = f"sampled {lat:.3f} s before it arrived (more than max_input_latency_s {c.max_input_latency_s} s)"
        return f"{type(r).__name__} {what}: refused"

    def tick(self, now_s: float | None = None) -> TickResult:
        """One control step at ``now_s`` (default: the clock)."""
        now = self.clock() if now_s is None else now_s
        inputs, fault = self._poll(now)
        pipe = self.pipeline
        for r in inputs:
            try:
                pipe.push(r)
            except (ValueError, TypeError) as exc:  # a refused layout: stop, latched, the reason
                fault = fault or f"input refused: {exc}"
        if pipe.rebaselined and self._pending is None:  # never under a hung call's feet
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
        self._send(safe.v_mps, safe.w_radps)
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

    def _send(self, v: float, w: float) -> None:
        try:
            self.actuator.send(v, w)
        except Exception as exc:  # the next ticks keep sending the (ramping) command
            self.actuator_failures += 1
            self.safety.latch(f"actuator failed: {type(exc).__name__}: {exc}")

    def ramp_down(self, sleep: Callable[[float], None] = time.sleep) -> None:
        """Brings the command to zero at the stop deceleration, a period at a time (the way
        every run ends; the layer stays latched until :meth:`SafetyLayer.resume`)."""
        self.safety.latch("stopping")
        c = self.safety.cfg
        n = 2 + math.ceil(
            max(abs(self.safety.v) / c.stop_decel_mps2, abs(self.safety.w) / c.stop_angular_decel_radps2)
            / self.period_s
        )
        for _ in range(n):
            if self.safety.v == 0.0 and self.safety.w == 0.0:
                break
            health = self.pipeline.health(self.clock())
            safe = self.safety.filter(None, health, None, self.clock())
            self._send(safe.v_mps, safe.w_radps)
            sleep(self.period_s)
        self._send(0.0, 0.0)

    def close(self) -> None:
        """Releases the policy worker (a call hung past its deadline is abandoned)."""
        if self._worker is not None:
            self._worker.shutdown()
            self._worker = None

    # ------------------------------------------------------------------ the loop

    def start(
        self, timeout_s: float | None = None, sleep: Callable[[float], None] = time.sleep
    ) -> None:
        """Collects garbage, waits for the first scan and odometry (checking the scan layout),
        sending zero commands meanwhile, then warms the policy up (one untimed call, zeros
        still sent at the loop's rate), resets it, and freezes the garbage collector's view of
        everything allocated so far (``gc.freeze``).

        Raises TimeoutError (naming the silent inputs) or ScanLayoutError.
        """
        timeout = self.safety.cfg.startup_timeout_s if timeout_s is None else timeout_s
        # A full collection of what the libraries and the policy allocated, before the first
        # command: with torch and rclpy loaded it takes ~100 ms here, more on a busy core,
        # which must not open a gap in the command stream once it has begun.
        gc.collect()
        t0 = self.clock()
        pipe = self.pipeline
        while not pipe.ready:
            now = self.clock()
            inputs, fault = self._poll(now)
            if fault is not None:
                raise RuntimeError(f"cannot start: {fault}")
            for r in inputs:
                pipe.push(r)  # a layout mismatch raises here, before any motion
            if self.log is not None and inputs:  # a replay of the log needs these too
                self.log.tick({"t_s": now, "phase": "start", "inputs": inputs})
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
        # One untimed warm-up call (first calls allocate, compiled kernels load), bounded by
        # the start-up timeout; zero commands keep going out at the loop's rate meanwhile (a
        # base's command watchdog must not see the start-up as silence).
        warm = _DaemonWorker("policy-warmup")  # a first call that hangs is abandoned
        call = warm.submit(
            self.policy.predict, pipe.observation(self.clock()), None, np.array([True]), True
        )
        t_warm = time.monotonic()  # a real wait, whatever clock the loop runs on
        try:
            while True:
                try:
                    call.result(timeout=self.period_s)  # the policy's own error raises here
                    break
                except FutureTimeout:
                    if time.monotonic() - t_warm > timeout:
                        raise TimeoutError(
                            f"the policy's first call did not return within {timeout:.1f} s"
                        ) from None
                    self.actuator.send(0.0, 0.0)
        finally:
            warm.shutdown()
        self.policy.reset()
        self._episode_start = True
        # Everything allocated so far (libraries, the policy, the warm-up) leaves the
        # collector's reach: a full collection in a process with torch and rclpy loaded takes
        # ~100 ms here (it broke a real-clock test's 0.2 s command gap), which the loop cannot
        # afford mid-run; afterwards a collection scans only what the loop itself allocates.
        # (The full collection ran before the first command; the warm-up's garbage is small.)
        gc.freeze()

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
            self.ramp_down(sleep)
            self.close()
            if self.log is not None:
                self.log.close()
