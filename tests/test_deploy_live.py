"""Faults injected mid-run into the real run loop (time.monotonic, real sleeps): each one must
end in a protective state and a command ramped to zero, with no gap in the command stream.

The robot drives at 0.8 m/s beside the person (a synthetic session, delivered on the steady
clock as a driver would); at FAULT_S the fault starts.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import threading
import time

import numpy as np
import pytest
from deploy_session import ConstPolicy, LiveSource, Session, TimedActuator, run_live

from accompany_gym.deploy import (
    DeployRunner,
    EmtmPacket,
    ObservationPipeline,
    SafetyConfig,
    ScanMsg,
    TwistMsg,
)

CFG = SafetyConfig()
FAULT_S = 1.0
RUN_S = 2.2
#: From full speed to zero at the stop deceleration, plus slack for this VM's scheduling.
STOP_S = 0.8 / CFG.stop_decel_mps2 + 0.25


def _sources(session, scan_fault=None, odom_fault=None):
    return [
        LiveSource(session, EmtmPacket),
        LiveSource(session, ScanMsg, scan_fault),
        LiveSource(session, TwistMsg, odom_fault),
    ]


def _after(t0, sent, t):
    return [(ts - t0, v, w) for ts, v, w in sent if ts - t0 >= t]


def _assert_ramped_to_zero(sent, t0, deadline_s):
    """Moving before the fault, at 0 by ``deadline_s``, never speeding up after the fault, no
    step larger than the stop ramp allows, no gap over 0.2 s in the command stream."""
    before = [v for ts, v, _ in sent if FAULT_S - 0.3 <= ts - t0 < FAULT_S]
    assert before and min(before) > 0.5, "the robot was not driving before the fault"
    after = _after(t0, sent, FAULT_S)
    stopped = [t for t, v, w in after if v == 0.0 and w == 0.0]
    assert stopped and stopped[0] <= deadline_s, (stopped[:1], deadline_s)
    vs = [v for _, v, _ in after]
    assert all(b <= a + 1e-12 for a, b in itertools.pairwise(vs)), "sped up after the fault"
    step = CFG.stop_decel_mps2 / 30.0 + 1e-9
    assert all(abs(b - a) <= step for a, b in itertools.pairwise(vs)), "a step, not a ramp"
    times = [ts for ts, _, _ in sent]
    assert max(np.diff(times)) < 0.2, "a gap in the command stream"


@pytest.mark.parametrize(
    "corrupt",
    [
        lambda r: dataclasses.replace(r, ranges=np.full_like(r.ranges, np.nan)),
        lambda r: dataclasses.replace(r, ranges=np.full_like(r.ranges, np.inf)),
        lambda r: dataclasses.replace(r, range_max_m=0.0),
        lambda r: dataclasses.replace(r, range_min_m=math.nan),
    ],
    ids=["all-nan", "all-inf", "range-max-0", "range-min-nan"],
)
def test_a_lidar_that_returns_nothing_valid_is_a_protective_stop(corrupt):
    session = Session(duration_s=RUN_S + 1.0)

    def fault(t, r):
        return corrupt(r) if t >= FAULT_S else r

    policy = ConstPolicy((0.8 / 1.5, 0.0))
    sent, runner, t0 = run_live(session, policy, _sources(session, scan_fault=fault), RUN_S)
    # Scans come at 10 Hz: the first bad one arrives within 0.1 s of the fault, and the stop
    # starts then, not only when the last good scan has aged past lidar_timeout_s (0.35 s).
    _assert_ramped_to_zero(sent, t0, FAULT_S + 0.1 + STOP_S)
    after = _after(t0, sent, FAULT_S)
    braking = [t for (t, v, _), (_, v_next, _) in itertools.pairwise(after) if v_next < v - 1e-9]
    assert braking and braking[0] <= FAULT_S + 0.1 + 0.12, braking[:1]
    assert runner.safety.counts["sensor_stale"] > 0
    assert any("scan refused" in why for _, why in runner.pipeline.rejected)


@pytest.mark.parametrize(
    "stamp",
    [lambda t: time.time(), lambda t: t + 30.0, lambda t: math.nan],
    ids=["wall-clock", "future", "nan"],
)
@pytest.mark.parametrize("stream", ["odom", "scan"])
def test_lying_arrival_stamps_then_silence_trip_the_watchdog(stamp, stream):
    """A driver that stamps its readings with the wall clock, in the future or NaN from the
    fault on, and goes silent 0.3 s later: those readings are refused, so the watchdog sees
    the silence (it used to read a negative age and never fire)."""
    session = Session(duration_s=RUN_S + 1.0)

    def lie(t, r):
        if t >= FAULT_S + 0.3:
            return None
        if t >= FAULT_S:
            return dataclasses.replace(r, arrival_s=stamp(r.arrival_s))
        return r

    kw = {"odom_fault": lie} if stream == "odom" else {"scan_fault": lie}
    policy = ConstPolicy((0.8 / 1.5, 0.0))
    sent, runner, t0 = run_live(session, policy, _sources(session, **kw), RUN_S)
    timeout = CFG.odom_timeout_s if stream == "odom" else CFG.lidar_timeout_s
    _assert_ramped_to_zero(sent, t0, FAULT_S + timeout + STOP_S + 0.1)
    assert runner.safety.counts["sensor_stale"] > 0
    assert runner.refused and "refused" in runner.refused[0][1]


def test_a_hung_policy_is_ramped_down_without_a_gap_in_the_commands():
    """predict blocks for 2 s mid-run: the loop keeps ticking at its rate, latches a fault at
    the deadline and ramps the wheels down while the call hangs (it used to leave the wheels
    at speed with no new command for 2 s)."""
    session = Session(duration_s=RUN_S + 1.0)
    t_start: list[float] = []

    def action(obs):
        if t_start and time.monotonic() - t_start[0] >= FAULT_S and not hung:
            hung.append(True)
            time.sleep(2.0)
        return (0.8 / 1.5, 0.0)

    hung: list[bool] = []
    policy = ConstPolicy(action)
    sources = _sources(session)
    orig_begin = sources[0].begin

    def begin(t0):
        t_start.append(t0)
        orig_begin(t0)

    sources[0].begin = begin
    sent, runner, t0 = run_live(session, policy, sources, RUN_S)
    assert hung
    _assert_ramped_to_zero(sent, t0, FAULT_S + CFG.policy_budget_s + 1 / 30 + STOP_S)
    assert runner.safety.counts["fault"] > 0
    assert "deadline" in (runner.safety.latched_reason or "") or runner.overruns >= 1


def test_every_run_ends_with_a_ramp_not_a_step():
    """A run that simply reaches its duration at 0.8 m/s ramps down at the stop deceleration
    before it returns; the last command is 0 and no step is larger than the ramp allows."""
    session = Session(duration_s=RUN_S + 1.0)
    policy = ConstPolicy((0.8 / 1.5, 0.0))
    sent, runner, t0 = run_live(session, policy, _sources(session), 1.0)
    vs = [v for _, v, _ in sent]
    assert max(vs) > 0.7 and vs[-1] == 0.0
    step = CFG.stop_decel_mps2 / 30.0 + 1e-9
    assert all(abs(b - a) <= max(step, CFG.max_accel_mps2 / 30.0 + 1e-9)
               for a, b in itertools.pairwise(vs))
    last_peak = max(i for i, v in enumerate(vs) if v >= max(vs) - 1e-9)
    ramp = [v for v in vs[last_peak:] if 0.0 < v < max(vs) - 0.05]
    assert len(ramp) >= 5  # it went down through the speeds in between


def test_a_slow_first_call_keeps_zero_commands_coming_through_the_start():
    """The warm-up call takes 0.6 s (kernels loading, a busy core): zero commands go out at
    the loop's rate meanwhile, so the stream has no gap from its first command on (it used
    to fall silent for the whole warm-up and the collection after it: 0.27 s seen in CI)."""
    session = Session(duration_s=RUN_S + 1.0)
    first = []

    def action(obs):
        if not first:
            first.append(time.monotonic())
            time.sleep(0.6)
        return (0.8 / 1.5, 0.0)

    sent, runner, t0 = run_live(session, ConstPolicy(action), _sources(session), 1.0)
    times = [ts for ts, _, _ in sent]
    assert max(np.diff(times)) < 0.1, "a gap in the command stream"
    during = [(v, w) for ts, v, w in sent if first[0] <= ts <= first[0] + 0.6]
    assert len(during) >= 10 and all(c == (0.0, 0.0) for c in during)
    assert max(v for _, v, _ in sent) > 0.5  # and then it drove


def test_a_first_call_that_never_returns_fails_the_start_in_its_time():
    """A policy whose first call hangs: start() raises TimeoutError after its timeout, not
    after the call, having sent only zeros."""
    session = Session(duration_s=RUN_S + 1.0)
    release = threading.Event()

    def action(obs):
        release.wait(10.0)
        return (0.8 / 1.5, 0.0)

    cfg = session.env_config()
    actuator = TimedActuator()
    sources = _sources(session)
    runner = DeployRunner(
        ConstPolicy(action), sources, actuator, session.ctrl_hz, ObservationPipeline(cfg),
        SafetyConfig(),
    )
    t0 = time.monotonic()
    for s in sources:
        s.begin(t0)
    try:
        with pytest.raises(TimeoutError, match="first call did not return within 0.5 s"):
            runner.start(timeout_s=0.5)
        assert time.monotonic() - t0 < 2.5
    finally:
        release.set()
    assert actuator.sent and all(v == 0.0 and w == 0.0 for _, v, w in actuator.sent)


def test_a_policy_hung_for_good_does_not_keep_the_process_from_ending():
    """A policy that hangs for good mid-run: the run ramps down and returns, and the process
    then exits (the policy's worker was a ThreadPoolExecutor's, which the interpreter joins at
    exit: the deploy process never ended)."""
    import subprocess
    import sys
    from pathlib import Path

    script = f"""
import sys, threading, time
sys.path.insert(0, {str(Path(__file__).parent)!r})
from deploy_session import ConstPolicy, LiveSource, Session, run_live
from accompany_gym.deploy import EmtmPacket, ScanMsg, TwistMsg
session = Session(duration_s=3.0)
calls = []
def action(obs):
    calls.append(1)
    if len(calls) > 15:  # the warm-up and 14 ticks, then for good
        threading.Event().wait()
    return (0.5, 0.0)
sources = [LiveSource(session, EmtmPacket), LiveSource(session, ScanMsg), LiveSource(session, TwistMsg)]
sent, runner, _ = run_live(session, ConstPolicy(action), sources, 1.5)
assert sent[-1][1] == 0.0 and runner.overruns >= 1
print("returned", flush=True)
"""
    t0 = time.monotonic()
    proc = subprocess.run(
        [sys.executable, "-c", script], capture_output=True, text=True, timeout=60
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "returned" in proc.stdout
    assert time.monotonic() - t0 < 30.0
