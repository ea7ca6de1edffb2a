"""The deployment fault table: each row injects its fault and checks the command stream.

Every test also checks that no command is non-finite, over the limits or changing faster
than the ramps allow (assert_command_stream_safe).
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest
from deploy_session import ConstPolicy, Session, assert_command_stream_safe, first_time, run_session

from accompany_gym.config import LidarConfig
from accompany_gym.deploy import (
    DeployRunner,
    EmtmPacket,
    NullActuator,
    ObservationPipeline,
    SafetyConfig,
    ScanLayoutError,
    ScanMsg,
    TwistMsg,
)
from accompany_gym.deploy.bag import ReplaySource
from accompany_gym.policy import PolicyTarget

DT = 1.0 / 30.0
CFG = SafetyConfig()


def _fault_after(t0, kind, change=None):
    """Drops (or changes) every reading of ``kind`` arriving after ``t0``."""

    def f(r):
        if isinstance(r, kind) and r.arrival_s > t0:
            return None if change is None else change(r)
        return r

    return f


def _state_at(results, t):
    return min(results, key=lambda r: abs(r.t_s - t)).safe


# ----------------------------------------------------------------------------- EMTM rows


@pytest.mark.parametrize(
    "name, change",
    [
        ("silent", None),
        # stale: the device keeps sending one frame (the same frame counter)
        ("stale", lambda p: dataclasses.replace(p, frame_id=10_000)),
        ("not tracking", lambda p: dataclasses.replace(p, tracking=False)),
        ("quality low", lambda p: dataclasses.replace(p, quality=0.05)),
    ],
)
def test_emtm_loss_holds_with_uncertain_flag_then_decelerates_to_stop(name, change):
    t_fault = 1.5
    s = Session(duration_s=4.0, fault=_fault_after(t_fault, EmtmPacket, change))
    res, _ = run_session(s, ConstPolicy((0.5, 0.0)))
    assert_command_stream_safe(res, CFG, DT)
    # Before: tracking, moving at the policy's 0.75 m/s (0.5 x 1.5 m/s).
    assert _state_at(res, 1.4).state == "ok"
    assert _state_at(res, 1.4).v_mps == pytest.approx(0.75)
    # Holding: within emtm_hold_s the policy's command passes, flagged uncertain.
    hold = [r for r in res if t_fault + 0.1 < r.t_s < t_fault + CFG.emtm_hold_s - 0.05]
    assert hold and all(r.safe.state == "person_uncertain" for r in hold)
    assert all(r.safe.v_mps == pytest.approx(0.75) for r in hold)
    # Then: decelerate to a stop with the normal ramp (0.75 / 1.5 m/s^2 = 0.5 s).
    t_lost = first_time(res, lambda r: r.safe.state == "person_lost", after=t_fault)
    assert t_fault + CFG.emtm_hold_s - 0.05 <= t_lost <= t_fault + CFG.emtm_hold_s + 0.1
    t_stop = first_time(res, lambda r: r.safe.v_mps == 0.0, after=t_lost)
    assert t_stop - t_lost <= 0.75 / CFG.max_accel_mps2 + DT + 1e-9
    assert all(r.safe.v_mps == 0.0 for r in res if r.t_s >= t_stop)


def test_emtm_low_quality_sample_is_uncertain_not_lost():
    s = Session(
        duration_s=2.0,
        fault=_fault_after(1.0, EmtmPacket, lambda p: dataclasses.replace(p, quality=0.3)),
    )
    res, runner = run_session(s, ConstPolicy())
    after = [r for r in res if r.t_s > 1.1]
    assert all(r.observation["emtm_status"][1] == 1.0 for r in after)  # one-hot "uncertain"
    assert all(r.safe.state == "person_uncertain" for r in after)
    assert all(r.safe.v_mps == pytest.approx(0.75) for r in after)


@pytest.mark.parametrize("kind", ["jump", "hemisphere"])
def test_emtm_pose_jump_or_hemisphere_flip_is_rejected(kind):
    bad_frames = {40, 41, 42}

    def change(p):
        if p.frame_id not in bad_frames:
            return p
        x, y, z = p.position_m
        pos = (x + 1.5, y - 1.0, z) if kind == "jump" else (-x, -y, -z)
        return dataclasses.replace(p, position_m=pos)

    s = Session(duration_s=2.0, fault=lambda r: change(r) if isinstance(r, EmtmPacket) else r)
    res, runner = run_session(s, ConstPolicy())
    reason = "pose jump" if kind == "jump" else "hemisphere flip"
    assert runner.pipeline.emtm.rejections[reason] == 3
    # The observed pose never shows the bad samples: always the true (0, 1).
    for r in res:
        if r.observation is not None and r.t_s > 0.1:
            assert r.observation["emtm_pose"][:2] == pytest.approx([0.0, 1.0], abs=1e-6)
    # and tracking resumes on the next good sample
    assert res[-1].safe.state == "ok"
    assert_command_stream_safe(res, CFG, DT)


# ----------------------------------------------------------------------------- LiDAR rows


def test_lidar_silent_is_a_protective_stop_and_scans_slower_than_control_are_not():
    s = Session(duration_s=4.0, fault=_fault_after(2.0, ScanMsg))
    res, _ = run_session(s, ConstPolicy((0.5, 0.0)))
    assert_command_stream_safe(res, CFG, DT)
    # 10 Hz scans under a 30 Hz loop: never stale while they come.
    assert all(r.safe.state == "ok" for r in res if 0.2 < r.t_s < 2.0 + CFG.lidar_timeout_s - 0.01)
    t_stale = first_time(res, lambda r: r.safe.state == "sensor_stale", after=2.0)
    assert t_stale <= 2.0 + CFG.lidar_timeout_s + DT
    t_stop = first_time(res, lambda r: r.safe.v_mps == 0.0, after=t_stale)
    assert t_stop - t_stale <= 0.75 / CFG.stop_decel_mps2 + DT + 1e-9


def test_lidar_rep117_values_in_the_observation():
    lidar = LidarConfig(
        num_beams=8, fov_rad=2 * math.pi, angle_min_rad=-math.pi, max_range_m=10.0, min_range_m=0.05
    )

    def change(r):
        if isinstance(r, ScanMsg):
            ranges = np.full(8, 3.0)
            ranges[1], ranges[2], ranges[3], ranges[4] = np.nan, np.inf, -np.inf, 0.01
            ranges[5] = 12.0  # beyond range_max: no return
            return dataclasses.replace(r, ranges=ranges)
        return r

    s = Session(duration_s=0.5, lidar=lidar, fault=change)
    res, _ = run_session(s, ConstPolicy())
    obs = res[-1].observation["lidar_ranges"]
    assert obs.tolist() == [3.0, 10.0, 10.0, 0.0, 0.0, 10.0, 3.0, 3.0]
    # -inf / below range_min read 0: something at the sensor, so the robot stops.
    assert res[-1].safe.state == "obstacle_stop"


@pytest.mark.parametrize(
    "n, angle_min, inc, ok",
    [
        (360, -math.pi, 2 * math.pi / 360, True),  # the policy's own layout
        (720, -math.pi, 2 * math.pi / 720, True),  # finer: resampled (nearest return per bin)
        (720, 0.0, 2 * math.pi / 720, True),  # another start angle of a full turn
        (180, -math.pi, 2 * math.pi / 180, False),  # coarser
        (270, -0.75 * math.pi, 1.5 * math.pi / 270, False),  # narrower field of view
    ],
)
def test_lidar_layout_mismatch_is_refused_at_start(n, angle_min, inc, ok):
    env_cfg = Session().env_config()
    pipe = ObservationPipeline(env_cfg)
    scan = ScanMsg(angle_min, inc, 0.05, 10.0, np.full(n, 4.0), 0.0, 0.0)
    src = ReplaySource([(0.0, scan), (0.0, TwistMsg(0.0, 0.0, 0.0))])
    act = NullActuator()
    runner = DeployRunner(ConstPolicy(), [src], act, 30.0, pipe, CFG, clock=lambda: 0.0)
    if ok:
        runner.start(timeout_s=0.0, sleep=lambda dt: None)
        assert pipe.scan_obs is not None and np.all(pipe.scan_obs == 4.0)
    else:
        with pytest.raises(ScanLayoutError, match="cannot fill the policy's layout"):
            runner.start(timeout_s=0.0, sleep=lambda dt: None)
    assert all(c == (0.0, 0.0) for c in act.commands)  # nothing but zero before the start


def test_resampling_keeps_the_nearest_return():
    env_cfg = Session(lidar=LidarConfig(num_beams=4)).env_config()
    pipe = ObservationPipeline(env_cfg)
    # Fine beam i points at -9pi/8 + i pi/4: policy beam j (at -pi + j pi/2) bins fine beams
    # 2j and 2j + 1. REP 117 combines as fmin: finite or -inf < +inf < NaN.
    ranges = np.array([np.nan, np.inf, 5.0, 1.0, -np.inf, 3.0, np.nan, 2.0])
    scan = ScanMsg(-math.pi - math.pi / 8, 2 * math.pi / 8, 0.05, 10.0, ranges, 0.0, 0.0)
    pipe.push(scan)
    assert pipe.scan_obs.tolist() == [10.0, 1.0, 0.0, 2.0]


# ----------------------------------------------------------------------------- zones


def test_obstacle_in_stop_zone_stops_in_time_and_resumes_when_clear():
    # A disc ahead at 0.5 m (inside footprint + stop length) between t = 1.5 and 2.5 s.
    def disc(t):
        return (0.6, 0.0, 0.1) if 1.5 <= t < 2.5 else (6.0, 0.0, 0.1)

    s = Session(duration_s=4.0, obstacles=[disc])
    res, _ = run_session(s, ConstPolicy((0.5, 0.0)))
    assert_command_stream_safe(res, CFG, DT)
    t_state = first_time(res, lambda r: r.safe.state == "obstacle_stop", after=1.0)
    assert 1.5 <= t_state <= 1.5 + DT  # the 1.5 s scan arrives at 1.5 s
    t_stop = first_time(res, lambda r: r.safe.v_mps == 0.0, after=1.5)
    assert t_stop - 1.5 <= 0.75 / CFG.stop_decel_mps2 + DT + 1e-9
    assert all(r.safe.v_mps == 0.0 for r in res if t_stop <= r.t_s < 2.5)
    t_go = first_time(res, lambda r: r.safe.v_mps > 0.0, after=2.5)
    assert 2.5 + CFG.resume_clear_s - 1e-9 <= t_go <= 2.5 + CFG.resume_clear_s + 2 * DT


def test_slow_zone_caps_speed_and_person_is_not_an_obstacle():
    # The person walks close beside (0.45 m to the left: inside the slow zone's width).
    s = Session(
        duration_s=2.0, person_robot=(0.3, 0.42, 0.0), obstacles=[lambda t: (1.0, -0.2, 0.1)]
    )
    res, _ = run_session(s, ConstPolicy((0.8, 0.0)))
    late = [r for r in res if r.t_s > 1.0]
    assert all(r.safe.state == "slow" for r in late)
    assert all(r.safe.v_mps == pytest.approx(CFG.slow_speed_mps) for r in late)
    # Without the obstacle, the tracked person alone does not slow the robot down (before the
    # first EMTM sample arrives, at 20 ms, their returns are obstacles: the robot waits).
    s2 = Session(duration_s=2.0, person_robot=(0.3, 0.42, 0.0))
    res2, _ = run_session(s2, ConstPolicy((0.5, 0.0)))
    assert res2[0].safe.state == "obstacle_stop"
    assert all(r.safe.state == "ok" for r in res2 if r.t_s > CFG.resume_clear_s + 0.1)


# ----------------------------------------------------------------------------- policy rows


@pytest.mark.parametrize("mode", ["nan", "inf", "raises", "wrong shape"])
def test_policy_failure_gives_zero_command_latched_until_resume(mode):
    def action(obs):
        if pol.calls > 30:
            if mode == "raises":
                raise RuntimeError("boom")
            return {"nan": (math.nan, 0.0), "inf": (0.2, math.inf), "wrong shape": (0.1, 0.2, 0.3)}[
                mode
            ]
        return (0.5, 0.2)

    pol = ConstPolicy(action)
    s = Session(duration_s=3.0)
    cfg = s.env_config()
    runner = DeployRunner(
        pol, [ReplaySource(s.readings())], NullActuator(), 30.0, ObservationPipeline(cfg), CFG
    )
    ticks = s.ticks()
    res = [runner.tick(t) for t in ticks[:60]]
    assert res[31].fault is not None and res[31].safe.state == "fault" and res[31].safe.latched
    # Back to good actions: still latched, ramps to zero with the stop deceleration.
    pol.action = (0.5, 0.2)
    res += [runner.tick(t) for t in ticks[60:75]]
    assert all(r.safe.state == "fault" for r in res[31:75])
    assert res[74].safe.v_mps == 0.0 and res[74].safe.w_radps == 0.0
    runner.safety.resume()
    res += [runner.tick(t) for t in ticks[75:]]
    assert res[-1].safe.state == "ok" and res[-1].safe.v_mps == pytest.approx(0.75)
    assert_command_stream_safe(res, CFG, DT)


def test_policy_overrunning_its_budget_is_a_latched_fault():
    def action(obs):
        if pol.calls == 20:
            time.sleep(CFG.policy_budget_s * 2)
        return (0.5, 0.0)

    pol = ConstPolicy(action)
    res, runner = run_session(Session(duration_s=1.5), pol, enforce_budget=True)
    assert runner.overruns == 1
    assert "deadline" in res[19].fault
    assert all(r.safe.state == "fault" for r in res[19:])
    assert res[-1].safe.v_mps == 0.0
    assert_command_stream_safe(res, CFG, DT)


def test_command_beyond_limits_or_abrupt_is_clamped_and_rate_limited():
    # +-1 flips every tick (1.5 m/s, 2 rad/s at the env's scale) against tighter safety limits.
    pol = ConstPolicy(lambda obs: (1.0, 1.0) if pol.calls % 2 else (-1.0, -1.0))
    res, _ = run_session(Session(duration_s=2.0), pol)
    assert_command_stream_safe(res, CFG, DT)
    assert max(r.safe.v_mps for r in res) <= CFG.max_speed_mps
    assert max(abs(r.safe.w_radps) for r in res) <= CFG.max_turn_rate_radps
    # It never gets near the raw +-1.5 m/s swings: the ramp allows 0.05 m/s per tick.
    assert max(abs(r.safe.v_mps) for r in res) <= CFG.max_accel_mps2 * DT * 1.01


# ----------------------------------------------------------------------------- clocks


@pytest.mark.parametrize("jump_s", [-10.0, +10.0])
def test_a_sender_clock_jump_is_refused_and_stops_the_robot(jump_s):
    """From t = 1 s the sender's stamps are off by jump_s: the data says it was sampled 10 s in
    the future or 10 s before it arrived, which the loop cannot tell from a lying clock or a
    queue of old messages: refused (with why), and the watchdogs stop the robot."""

    def change(r):
        if isinstance(r, (EmtmPacket, ScanMsg)) and r.arrival_s > 1.0:
            return dataclasses.replace(r, latency_s=r.latency_s - jump_s)
        return r

    pol = ConstPolicy((0.5, 0.0))
    s = Session(duration_s=3.0, fault=change)
    res, runner = run_session(s, pol)
    assert_command_stream_safe(res, CFG, DT)
    assert all(r.safe.v_mps == pytest.approx(0.75) for r in res if 0.6 < r.t_s < 1.0)
    word = "future" if jump_s > 0 else "before it arrived"
    assert runner.refused and all(word in why for _, why in runner.refused)
    late = [r for r in res if r.t_s > 1.0 + CFG.lidar_timeout_s + 0.8 / CFG.stop_decel_mps2 + 0.05]
    assert late and all(r.safe.v_mps == 0.0 and r.safe.w_radps == 0.0 for r in late)
    assert all(r.safe.state in ("sensor_stale", "person_lost") for r in late)


def test_a_late_burst_after_a_silence_does_not_restart_the_robot():
    """The scan link stalls from 1.0 s to 2.6 s; then everything queued arrives at once, each
    scan as old as it is. The ones sampled more than max_input_latency_s before they arrived
    are refused (the watchdogs count from arrival, so they would look fresh): the robot stays
    stopped through the stall and goes on with the recent ones."""

    def change(r):
        if isinstance(r, ScanMsg) and 1.0 < r.sample_s < 2.6:
            return dataclasses.replace(r, arrival_s=2.6, latency_s=2.6 - r.sample_s)
        return r

    s = Session(duration_s=4.0, fault=change)
    res, runner = run_session(s, ConstPolicy((0.5, 0.0)))
    assert_command_stream_safe(res, CFG, DT)
    late = [why for _, why in runner.refused if "before it arrived" in why]
    assert len(late) >= 9  # the scans sampled 1.1 .. 2.0 s
    assert all(r.safe.v_mps == 0.0 for r in res if 1.0 + CFG.lidar_timeout_s + 0.3 <= r.t_s < 2.6)
    assert _state_at(res, 2.3).state == "sensor_stale"
    assert _state_at(res, 3.9).state == "ok"


def test_loop_stall_forward_trips_the_watchdogs():
    # The loop itself stalls for 1 s (no ticks); afterwards the inputs are stale until new ones.
    s = Session(duration_s=3.0, fault=lambda r: None if 1.0 < r.arrival_s < 2.0 else r)
    res, _ = run_session(s, ConstPolicy((0.5, 0.0)))
    assert_command_stream_safe(res, CFG, DT)
    assert _state_at(res, 1.6).state == "sensor_stale"
    assert _state_at(res, 2.9).state == "ok"


# ----------------------------------------------------------------------------- bundles


def test_bundle_for_another_layout_is_refused_at_start():
    from agents import make_policy
    from agents.learned import BundleError

    cfg = Session(lidar=LidarConfig(num_beams=64)).env_config()
    with pytest.raises(BundleError, match="layout"):
        make_policy("dagger", PolicyTarget(cfg))


class _Flaky:
    """An actuator that raises on cue, recording what it was asked to send."""

    def __init__(self, fail_from: int) -> None:
        self.fail_from = fail_from
        self.sent: list[tuple[float, float]] = []

    def send(self, v_mps: float, w_radps: float) -> None:
        self.sent.append((v_mps, w_radps))
        if len(self.sent) >= self.fail_from:
            raise OSError("CAN bus error")


@pytest.mark.parametrize("kind", ["non-reading", "source raises", "actuator raises"])
def test_a_broken_driver_latches_a_fault_and_ramps_down(kind):
    """A source that returns something that is not a reading, or raises, and an actuator that
    raises: a latched fault and a ramp to zero (the loop goes on); the tick never raises."""
    s = Session(duration_s=3.0)
    replay = ReplaySource(s.readings())

    class Source:
        calls = 0

        def poll(self, now_s):
            Source.calls += 1
            got = replay.poll(now_s)
            if Source.calls > 30 and kind == "non-reading":
                return [*got, {"ranges": [1.0]}]
            if Source.calls > 30 and kind == "source raises":
                raise RuntimeError("driver crashed")
            return got

    actuator = _Flaky(31 if kind == "actuator raises" else 10**9)
    runner = DeployRunner(
        ConstPolicy((0.5, 0.0)), [Source()], actuator, 30.0, ObservationPipeline(s.env_config()),
        CFG,
    )
    res = [runner.tick(t) for t in s.ticks()]
    assert res[25].safe.state == "ok" and res[25].safe.v_mps > 0.5
    assert all(r.safe.state == "fault" for r in res[32:])
    assert res[-1].safe.v_mps == 0.0
    assert_command_stream_safe(res, CFG, DT)
    if kind == "actuator raises":
        assert runner.actuator_failures > 0 and actuator.sent[-1] == (0.0, 0.0)


def test_a_policy_asking_for_more_than_the_limits_gets_exactly_the_limits():
    """Full speed and full turn (1.5 m/s, 2 rad/s at the env's scale) held for 3 s against the
    safety limits 1.2 m/s and 1.5 rad/s (forward and reverse): the command settles on the
    limits, never beyond."""
    for sign in (1.0, -1.0):
        pol = ConstPolicy((sign, sign))
        res, _ = run_session(Session(duration_s=3.0, v_mps=0.0), pol)
        assert_command_stream_safe(res, CFG, DT)
        v_lim = CFG.max_speed_mps if sign > 0 else CFG.max_reverse_speed_mps
        assert res[-1].safe.v_mps == pytest.approx(sign * v_lim, abs=1e-12)
        assert res[-1].safe.w_radps == pytest.approx(sign * CFG.max_turn_rate_radps, abs=1e-12)


def test_the_safety_layer_alone_never_passes_a_non_finite_command():
    """Defence in depth: whoever calls the layer (not only the runner, which checks first), a
    NaN or infinite command latches a fault and the output stays finite and ramps down."""
    from accompany_gym.deploy.safety import Health, SafetyLayer

    layer = SafetyLayer(CFG, LidarConfig(num_beams=360), DT)
    healthy = Health(0.0, False, 0.0, 0.0)
    ranges = np.full(360, 10.0, np.float32)
    for _ in range(30):
        out = layer.filter((0.8, 0.3), healthy, ranges, 0.0)
    assert out.state == "ok" and out.v_mps > 0.7
    for bad in ((math.nan, 0.0), (0.5, math.inf), (-math.inf, math.nan)):
        out = layer.filter(bad, healthy, ranges, 0.0)
        assert math.isfinite(out.v_mps) and math.isfinite(out.w_radps)
        assert out.state == "fault" and out.latched
    for _ in range(30):
        out = layer.filter((0.8, 0.3), healthy, ranges, 0.0)
    assert out.v_mps == 0.0 and out.w_radps == 0.0  # latched until resume()


def test_readings_stamped_with_no_time_are_refused_not_a_crash():
    """A driver that stamps None, text or a numpy scalar: the first two are refused like a
    future stamp, the numpy one is a time like any other; the tick never raises."""
    s = Session(duration_s=1.0)
    good = ReplaySource(s.readings())

    class Source:
        def poll(self, now_s):
            out = good.poll(now_s)
            return [
                *out,
                TwistMsg(0.5, 0.0, None),
                TwistMsg(0.5, 0.0, "soon"),
                TwistMsg(0.5, 0.0, np.float32(now_s)),
            ]

    runner = DeployRunner(
        ConstPolicy((0.5, 0.0)), [Source()], NullActuator(), 30.0,
        ObservationPipeline(s.env_config()), CFG,
    )
    res = [runner.tick(t) for t in s.ticks()]
    assert all(r.fault is None for r in res[1:])
    assert len(runner.refused) == 2 * len(res)
    assert "not a finite time" in runner.refused[0][1]


# ----------------------------------------------------------------------------- late scans


class _WallWorld:
    """A closed loop for the safety layer: the robot's pose follows the commands it is sent
    (an ideal drive, zero-order hold over each tick) towards a wall across its path at
    x = ``wall_x_m``. The LiDAR samples the true pose every ``grid`` ticks (3: 10 Hz under
    the 30 Hz loop), only every ``scan_every``-th scan is delivered, ``scan_latency_s`` after
    it was taken; odometry reports the executed twist every tick; the person walks 1 m to the
    robot's left."""

    def __init__(self, scan_latency_s, scan_every, grid=3, wall_x_m=4.0):
        from accompany_gym.sensors.lidar import RayCaster, beam_angles

        self.lidar = LidarConfig(num_beams=360)
        self.caster = RayCaster(beam_angles(self.lidar), self.lidar.max_range_m)
        self.wall = np.array([[wall_x_m, -20.0, wall_x_m, 20.0]])
        self.latency = scan_latency_s
        self.scan_every = scan_every
        self.grid = grid
        self.pose = (0.0, 0.0, 0.0)
        self.cmd = (0.0, 0.0)
        self.t = 0.0
        self.k = 0
        self.queue = []  # scans taken, not yet arrived
        self.poses = []

    def send(self, v_mps, w_radps):  # the actuator
        self.cmd = (v_mps, w_radps)

    def poll(self, now_s):  # the drivers, at the start of each tick
        from accompany_gym.geometry import compose_pose, unicycle_step

        if now_s > self.t:  # the last command ran from the last tick to now
            self.pose = unicycle_step(*self.pose, *self.cmd, now_s - self.t)
            self.t = now_s
        self.poses.append(self.pose)
        out = [
            TwistMsg(self.cmd[0], self.cmd[1], now_s),
            EmtmPacket((0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0), True, 1.0, 0.0, self.k, now_s, 0.0),
        ]
        if self.k % self.grid == 0 and (self.k // self.grid) % self.scan_every == 0:
            px, py, _ = compose_pose(self.pose, (0.0, 1.0, 0.0))
            ranges = self.caster.cast(self.pose, np.array([[px, py]]), np.array([0.2]), self.wall)
            self.queue.append(
                ScanMsg(
                    self.lidar.angle_min_rad,
                    self.lidar.fov_rad / self.lidar.num_beams,
                    self.lidar.min_range_m,
                    self.lidar.max_range_m,
                    ranges,
                    now_s + self.latency,
                    self.latency,
                )
            )
        self.k += 1
        out += [m for m in self.queue if m.arrival_s <= now_s + 1e-12]
        self.queue = [m for m in self.queue if m.arrival_s > now_s + 1e-12]
        return out

    def clearance_m(self, radius_m):
        """The smallest gap between the footprint and the wall over the run [m]."""
        return min(self.wall[0, 0] - x for x, _, _ in self.poses) - radius_m


def _drive_at_wall(safety, w_norm, latency_s, scan_every, grid=3, duration_s=6.0):
    world = _WallWorld(latency_s, scan_every, grid)
    cfg = Session(lidar=world.lidar).env_config()
    runner = DeployRunner(
        ConstPolicy((0.8, w_norm)),  # 1.2 m/s: the safety layer's speed limit
        [world],
        world,
        1.0 / DT,
        ObservationPipeline(cfg),
        safety,
        enforce_budget=False,
    )
    res = [runner.tick(k * DT) for k in range(int(duration_s / DT))]
    return world.clearance_m(cfg.robot.radius_m), res


#: The stop zone alone (the slow zone's cap at the speed limit): what a robot relies on when
#: an obstacle appears inside the slow zone, or on a setup that slows down for nothing.
STOP_ZONE_ONLY = dataclasses.replace(CFG, slow_speed_mps=CFG.max_speed_mps)


@pytest.mark.parametrize("w_norm", [0.0, 0.1])
@pytest.mark.parametrize("latency_s, scan_every", [(0.0, 1), (0.05, 1), (0.3, 1), (0.15, 3)])
def test_a_late_scan_is_moved_by_the_odometry_so_the_robot_stops_as_with_a_fresh_one(
    latency_s, scan_every, w_norm, monkeypatch
):
    """The robot drives at a wall at the speed limit (straight, or turning), with 10 Hz
    scans on time, 50 ms or 0.3 s late, or 0.15 s late with two of three lost (returns up to
    ~0.45 s old: 0.54 m at 1.2 m/s, about the whole stop zone). The layer places each return
    where it is now from the odometry since the scan was taken, so it stops where it stops
    with a fresh scan every tick (within one tick's travel), clear of the wall. Taking the
    returns as seen now instead, the late robots drive into the wall."""
    ideal, _ = _drive_at_wall(STOP_ZONE_ONLY, w_norm, 0.0, 1, grid=1)
    assert ideal > 0.0
    gap, res = _drive_at_wall(STOP_ZONE_ONLY, w_norm, latency_s, scan_every)
    assert_command_stream_safe(res, STOP_ZONE_ONLY, DT)
    assert max(r.safe.v_mps for r in res) == pytest.approx(CFG.max_speed_mps)
    assert abs(gap - ideal) <= CFG.max_speed_mps * DT + 1e-9
    assert res[-1].safe.state == "obstacle_stop" and res[-1].safe.v_mps == 0.0
    assert not any(r.safe.state == "sensor_stale" for r in res[10:])
    # With the default slow zone too, the late scan stops where the fresh one does.
    ideal_slow, _ = _drive_at_wall(CFG, w_norm, 0.0, 1, grid=1)
    gap_slow, _ = _drive_at_wall(CFG, w_norm, latency_s, scan_every)
    assert abs(gap_slow - ideal_slow) <= CFG.max_speed_mps * DT + 1e-9

    from accompany_gym.deploy.safety import SafetyLayer

    monkeypatch.setattr(SafetyLayer, "scan_origin", lambda self, age: None)
    old, _ = _drive_at_wall(STOP_ZONE_ONLY, w_norm, latency_s, scan_every)
    if latency_s >= 0.15:
        assert old < 0.0
    assert old < gap - 0.02
