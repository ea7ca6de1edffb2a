"""The deployment's rclpy node on a real ROS 2 middleware (Fast DDS, this machine only).

The node is started as ``python -m accompany_gym.deploy run`` starts it (``"transport":
"ros2"``), in a subprocess; a peer node in this process publishes a recorded session
(``record-sim`` of ``SideBySideLine-v0``: LaserScan, Odometry, PoseStamped and the EMTM status
DiagnosticArray, stamped with the ROS clock as a driver does) and records ``/cmd_vel``.

Shown: the readings the node logged are the messages the peer sent and the node's commands
equal the shadow replay of its own log (the observation contract through real messages); a
silent topic, stamps in the future, a QoS mismatch, a burst of late messages, the node killed
and restarted, and the Nav2-style stop / hold / resume each end in the documented protective
behaviour; every case fails if the protection is missing (the robot is seen driving before).

Needs rclpy (``pip install -e ".[ros2]"``); skipped without it unless
``ACCOMPANY_GYM_REQUIRE_ROS2=1`` (CI sets it, so there a missing install fails). DDS discovery
is kept on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``, set below before any
node starts, and checked by every node); each pytest worker has its own ROS domain.
"""

from __future__ import annotations

import functools
import itertools
import math
import os
import signal
import time

import numpy as np
import pytest

os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.pop("ROS_STATIC_PEERS", None)
os.environ.pop("ROS_LOCALHOST_ONLY", None)  # deprecated in Jazzy; it would override the above
_worker = os.environ.get("PYTEST_XDIST_WORKER", "gw0")
os.environ["ROS_DOMAIN_ID"] = str(60 + int(_worker[2:] or 0) % 40)

if os.environ.get("ACCOMPANY_GYM_REQUIRE_ROS2") == "1":
    import rclpy  # noqa: F401  (CI: a missing ROS 2 install is a failure, not a skip)
else:
    pytest.importorskip("rclpy", reason="ROS 2 tests need rclpy: pip install -e '.[ros2]'")

from accompany_gym.deploy import EmtmPacket, ScanMsg, TwistMsg  # noqa: E402
from accompany_gym.deploy.ros2 import discovery_is_local, require_local_discovery  # noqa: E402
from eval.ros2_peer import DeployNode, Peer, first  # noqa: E402

pytestmark = pytest.mark.ros2

RATE_HZ = 30.0
SAFETY = {"startup_timeout_s": 20.0}
BASE_CONFIG = {
    "env_id": "SideBySideLine-v0",
    "policy": "scripted",
    "transport": "ros2",
    "rate_hz": RATE_HZ,
    "safety": SAFETY,
    "emtm": {"position_unit_m": 1.0, "receiver_pose_person": [0.0, 0.0, 0.0]},
}
#: From full speed to zero at the stop deceleration, plus the watchdog, plus this VM's jitter.
STOP_S = 0.35 + 1.5 / 3.0 + 0.5


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    """10 s of SideBySideLine-v0 driven by the MPC, recorded as a ROS 2 bag and read back."""
    import gymnasium as gym

    from accompany_gym.deploy.bag import read_bag
    from accompany_gym.deploy.sim import record_sim
    from agents import make_policy

    out = tmp_path_factory.mktemp("ros2") / "line_bag"
    env = gym.make("SideBySideLine-v0")
    record_sim(env, make_policy("mpc", env), out, seed=0, max_steps=300)
    bag = read_bag(out)
    t0 = bag.readings[0][0]
    return [(t - t0, r) for t, r in bag.readings]


class _NotDriving(AssertionError):
    """A run's precondition failed: the robot was not driving when the fault came, so the run
    shows nothing about the protection (on this VM a stall of the peer's publishing longer
    than a watchdog stops the robot by itself now and then)."""


def _moving_before(peer, t_s, window_s=0.5):
    cmds = [v for t, v, _ in peer.commands if t_s - window_s <= t < t_s]
    if not (cmds and min(cmds) > 0.3):
        raise _NotDriving(f"the robot was not driving before the fault: {cmds[-5:]}")


def _until_driving(test, attempts=3):
    """Runs a fault test again (in a fresh folder) when its precondition failed: the robot
    was not driving before the fault. A failure of the protection itself fails at once."""

    @functools.wraps(test)
    def run(session, tmp_path):
        for k in range(attempts):
            folder = tmp_path / f"attempt{k}"
            folder.mkdir()
            try:
                return test(session, folder)
            except _NotDriving:
                if k == attempts - 1:
                    raise

    return run


def _stopped_by(peer, t_fault, deadline_s):
    """Zero within deadline_s of the fault, and never moving again after that."""
    after = peer.commands_after(t_fault)
    t_zero = first(after, lambda v, w: v == 0.0 and w == 0.0)
    assert t_zero - t_fault <= deadline_s, (t_zero - t_fault, after[:5])
    later = [c for c in after if c[0] >= t_zero]
    assert all(v == 0.0 and w == 0.0 for _, v, w in later), "moved again after stopping"
    return t_zero - t_fault


def _log_states(node):
    from accompany_gym.deploy.log import read_log

    _, ticks = read_log(node.log_path())
    return [t for t in ticks if t.get("phase") != "start"]


def test_the_tests_refuse_to_start_a_node_without_local_discovery(monkeypatch):
    assert discovery_is_local()
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")
    with pytest.raises(RuntimeError, match="LOCALHOST"):
        require_local_discovery()
    with pytest.raises(RuntimeError, match="LOCALHOST"):
        Peer()


def test_commands_through_real_topics_equal_the_shadow_replay(session, tmp_path):
    from accompany_gym.deploy.config import DeployConfig
    from accompany_gym.deploy.log import read_log
    from accompany_gym.deploy.replay import load_log_session, shadow
    from accompany_gym.policy import PolicyTarget
    from agents import make_policy

    peer = Peer()
    node = DeployNode(BASE_CONFIG, tmp_path, duration_s=7.0)
    try:
        peer.wait_for_node(node)
        peer.play(session)
        assert node.wait() == 0, node.stderr()[-3000:]
    finally:
        peer.close()
    # The node logged what the peer sent: every scan and EMTM pose, value for value.
    header, tick_iter = read_log(node.log_path())
    ticks = list(tick_iter)
    logged = [r for t in ticks for r in t["inputs"]]
    sent_scans = [s.reading for s in peer.sent if s.kind == "scan"]
    got_scans = [r for r in logged if isinstance(r, ScanMsg)]
    assert len(got_scans) > 50
    def key(ranges):
        return np.asarray(ranges, dtype=np.float32).astype(np.float64).tobytes()

    sent_by_ranges = {key(x.ranges): x for x in sent_scans}
    assert len(sent_by_ranges) > 0.9 * len(sent_scans)  # the scans differ from one another
    for g in got_scans:  # every scan the node logged is one the peer sent, beam for beam
        match = sent_by_ranges.get(np.asarray(g.ranges, dtype=np.float64).tobytes())
        assert match is not None
        assert g.angle_min_rad == pytest.approx(match.angle_min_rad, abs=1e-6)
        assert g.angle_increment_rad == pytest.approx(match.angle_increment_rad, abs=1e-7)
        assert 0.0 <= g.latency_s - match.latency_s < 0.1  # the transit, from the stamp
    got_emtm = [r for r in logged if isinstance(r, EmtmPacket) and r.status != "lost"]
    sent_emtm = {s.reading.position_m: s.reading for s in peer.sent if s.kind == "emtm"}
    assert len(got_emtm) > 100
    for g in got_emtm:  # every pose the node logged is one the peer sent, exactly
        match = sent_emtm.get(tuple(g.position_m))
        assert match is not None and match.quaternion_xyzw == tuple(g.quaternion_xyzw)
        assert g.status == (match.status or "tracking")
    odom = [r for r in logged if isinstance(r, TwistMsg)]
    assert len(odom) > 100
    # The shadow replay of the node's log gives the node's commands.
    dcfg = DeployConfig.from_dict(header["deploy_config"])
    env_cfg = dcfg.env_config()
    policy = make_policy("scripted", PolicyTarget(env_cfg, dcfg.env_id))
    _, log_session = load_log_session(node.log_path())
    run = shadow(log_session, policy, env_cfg, dcfg.emtm, dcfg.lidar, dcfg.safety)
    assert run.report.compared > 150
    assert run.report.max_abs_dv_mps <= 1e-5 and run.report.max_abs_dw_radps <= 1e-5
    # What reached /cmd_vel is what the node logged it sent, in order.
    sent_cmds = [tuple(t["cmd"]) for t in ticks if t.get("phase") != "start"]
    received = [(v, w) for _, v, w in peer.commands]
    moving = [c for c in sent_cmds if c != (0.0, 0.0)]
    assert len(moving) > 100
    k = received.index(moving[0])
    assert received[k : k + len(moving)] == moving


def _fault_run(session, tmp_path, change, fault_at_s=4.0, config=None, play_s=8.0):
    peer = Peer()
    node = DeployNode(config or BASE_CONFIG, tmp_path, duration_s=play_s - 1.0)
    try:
        peer.wait_for_node(node)
        t0 = time.monotonic()

        def shifted(t, r):
            return change(t, r) if t >= fault_at_s else (r, 0.0)

        peer.play([(t, r) for t, r in session if t < play_s], shifted)
        rc = node.wait()
    finally:
        peer.close()
    return peer, node, rc, t0 + fault_at_s


@_until_driving
def test_a_silent_scan_topic_stops_the_robot(session, tmp_path):
    peer, node, rc, t_fault = _fault_run(
        session, tmp_path, lambda t, r: None if isinstance(r, ScanMsg) else (r, 0.0)
    )
    assert rc == 0, node.stderr()[-2000:]
    _moving_before(peer, t_fault)
    _stopped_by(peer, t_fault, STOP_S)
    assert any(t["state"] == "sensor_stale" for t in _log_states(node))


@_until_driving
def test_stamps_in_the_future_are_refused_and_stop_the_robot(session, tmp_path):
    def future(t, r):
        return (r, 0.0) if isinstance(r, TwistMsg) else (r, 5.0)  # scans and EMTM 5 s ahead

    peer, node, rc, t_fault = _fault_run(session, tmp_path, future)
    assert rc == 0, node.stderr()[-2000:]
    _moving_before(peer, t_fault)
    _stopped_by(peer, t_fault, STOP_S)
    states = _log_states(node)
    assert any(t["state"] in ("sensor_stale", "person_lost") for t in states)


@_until_driving
def test_a_burst_of_late_messages_does_not_move_the_robot(session, tmp_path):
    """The scan link stalls at 4 s; at 6 s the scans queued from 4 s to 5 s arrive at once,
    each stamped when it was sampled (1 to 2 s old), and the link stays silent until 6.5 s.
    The robot stops on the silence and does not restart on the old scans: the node refuses
    them as late (the watchdogs count from arrival, so they would look fresh)."""
    held: list[tuple[float, ScanMsg]] = []
    t_burst: list[float] = []
    peer = Peer()
    node = DeployNode(BASE_CONFIG, tmp_path, duration_s=7.5)

    def change(t, r):
        if not isinstance(r, ScanMsg) or t < 4.0:
            return (r, 0.0)
        if t < 5.0:
            held.append((t, r))
            return None
        if t >= 6.0 and not t_burst:
            t_burst.append(time.monotonic())
            for t_old, old in held:
                peer.publish(old, stamp_shift_s=-(t - t_old))
        return None if t < 6.5 else (r, 0.0)

    try:
        peer.wait_for_node(node)
        t0 = time.monotonic()
        peer.play([(t, r) for t, r in session if t < 8.5], change)
        rc = node.wait()
    finally:
        peer.close()
    assert rc == 0, node.stderr()[-2000:]
    t_fault = t0 + 4.0
    _moving_before(peer, t_fault)
    during = [c for c in peer.commands if t_fault + STOP_S <= c[0] < t_burst[0] + 0.45]
    assert during and all(v == 0.0 and w == 0.0 for _, v, w in during)
    assert any(t["state"] == "sensor_stale" for t in _log_states(node))
    t_go = first(peer.commands_after(t_burst[0] + 0.5), lambda v, w: v > 0.05)
    assert t_go < t_burst[0] + 1.5  # and goes on once fresh scans come back


def test_a_qos_mismatch_is_reported_and_never_moves_the_robot_and_back(session, tmp_path):
    # Best-effort scans to a reliable subscription: incompatible, nothing arrives.
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    cfg = {**BASE_CONFIG, "ros2": {"sensor_qos": "reliable"}, "safety": {"startup_timeout_s": 10.0}}
    peer = Peer(scan_qos="best_effort")
    node = DeployNode(cfg, tmp_path / "a", duration_s=5.0)
    try:
        peer.wait_for_node(node, scans=False)
        t_end = time.monotonic() + 30.0
        while node.proc.poll() is None and time.monotonic() < t_end:
            peer.play([(t, r) for t, r in session if t < 1.0])
        rc = node.wait()
    finally:
        peer.close()
    err = node.stderr()
    assert rc == 2 and "no LiDAR scan" in err, err[-2000:]
    assert "incompatible QoS" in err
    assert peer.commands and all(v == 0.0 and w == 0.0 for _, v, w in peer.commands)
    # And back: reliable scans to the default best-effort (sensor data) subscription work.
    peer = Peer(scan_qos="reliable")
    node = DeployNode(BASE_CONFIG, tmp_path / "b", duration_s=3.0)
    try:
        peer.wait_for_node(node)
        peer.play([(t, r) for t, r in session if t < 4.0])
        assert node.wait() == 0, node.stderr()[-2000:]
    finally:
        peer.close()
    assert max(v for _, v, _ in peer.commands) > 0.3
    assert "incompatible QoS" not in node.stderr()


@_until_driving
def test_a_killed_node_goes_silent_and_a_restarted_one_starts_from_rest(session, tmp_path):
    peer = Peer()
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    node = DeployNode(BASE_CONFIG, tmp_path / "a", duration_s=30.0)
    try:
        peer.wait_for_node(node)
        killed = []

        def kill_at_3s(t, r):
            if t >= 3.0 and not killed:
                node.proc.send_signal(signal.SIGKILL)
                killed.append(time.monotonic())
            return (r, 0.0)

        peer.play([(t, r) for t, r in session if t < 4.0], kill_at_3s)
        node.wait()
        _moving_before(peer, killed[0])
        # Killed: no further command at all (the base's own cmd_vel timeout must stop it;
        # docs/deployment.md). Nothing arrives later than the kill plus one period in flight.
        assert all(t <= killed[0] + 0.2 for t, _, _ in peer.commands)
        # Restarted: it waits for the sensors at zero, then ramps up from rest.
        n_before = len(peer.commands)
        node2 = DeployNode(BASE_CONFIG, tmp_path / "b", duration_s=3.0)
        peer.wait_for_node(node2)
        peer.play([(t, r) for t, r in session if 4.0 <= t < 8.0])
        assert node2.wait() == 0, node2.stderr()[-2000:]
    finally:
        peer.close()
    new = peer.commands[n_before:]
    assert new and new[0][1] == 0.0
    dt = 1.0 / RATE_HZ
    accel = 1.5  # SafetyConfig.max_accel_mps2
    for (_, v0, _), (_, v1, _) in itertools.pairwise(new):
        assert v1 - v0 <= accel * dt + 1e-9
    assert max(v for _, v, _ in new) > 0.3


@_until_driving
def test_stop_hold_resume_through_real_topics(session, tmp_path):
    """An obstacle appears 0.5 m ahead in the scans from 3 s to 4.5 s (Nav2's collision-monitor
    acceptance): stop, hold while it is there, resume after it is gone."""
    import dataclasses

    def obstacle(t, r):
        if isinstance(r, ScanMsg) and t < 4.5:
            ranges = np.array(r.ranges, dtype=np.float64)
            n = len(ranges)
            ahead = np.abs(((r.angle_min_rad + np.arange(n) * r.angle_increment_rad) + math.pi) % (2 * math.pi) - math.pi) < 0.2
            ranges[ahead] = 0.5
            return (dataclasses.replace(r, ranges=ranges), 0.0)
        return (r, 0.0)

    peer, node, rc, t_fault = _fault_run(session, tmp_path, obstacle, fault_at_s=3.0, play_s=7.0)
    assert rc == 0, node.stderr()[-2000:]
    _moving_before(peer, t_fault)
    hazard_end = t_fault + 1.5
    during = [c for c in peer.commands if t_fault + STOP_S <= c[0] < hazard_end]
    assert during and all(v == 0.0 for _, v, _ in during)  # stopped and held
    t_go = first(peer.commands_after(hazard_end), lambda v, w: v > 0.05)
    assert t_go - hazard_end < 1.0  # resumed
    assert any(t["state"] == "obstacle_stop" for t in _log_states(node))


def test_ros_parameters_override_the_config(session, tmp_path):
    """``--ros-args -p scan_topic:=/front/scan -p rate_hz:=30.0``: the node listens there."""
    from accompany_gym.deploy.bag import TopicConfig

    peer = Peer(topics=TopicConfig(scan="/front/scan"))
    node = DeployNode(
        BASE_CONFIG,
        tmp_path,
        duration_s=2.5,
        ros_args=["--ros-args", "-p", "scan_topic:=/front/scan", "-p", "rate_hz:=30.0"],
    )
    try:
        peer.wait_for_node(node)
        peer.play([(t, r) for t, r in session if t < 3.5])
        assert node.wait() == 0, node.stderr()[-2000:]
    finally:
        peer.close()
    assert "scan /front/scan" in (tmp_path / "node.out").read_text()
    assert max(v for _, v, _ in peer.commands) > 0.3
    # A parameter the config refuses is refused the same way, before any node spins.
    (tmp_path / "bad").mkdir()
    bad = DeployNode(BASE_CONFIG, tmp_path / "bad", 1.0, ["--ros-args", "-p", "sensor_qos:=fast"])
    assert bad.wait() == 2 and "sensor_qos" in bad.stderr()
