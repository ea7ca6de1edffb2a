"""The other end of the deploy node on ROS 2: a peer node that plays a recorded session onto
the robot's topics with real stamps (faults injected on cue) and records every ``cmd_vel``;
and the deploy node itself, started as ``python -m accompany_gym.deploy run`` starts it, in a
subprocess. Used by ``tests/test_deploy_ros2.py`` and ``eval/bench_ros2.py``; needs rclpy.

Every node here starts after :func:`accompany_gym.deploy.ros2.require_local_discovery` (DDS
stays on this machine).
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseStamped, Twist
from nav_msgs.msg import Odometry
from rclpy import qos as rclpy_qos
from rclpy.executors import SingleThreadedExecutor
from sensor_msgs.msg import LaserScan

from accompany_gym.deploy import EmtmPacket, ScanMsg, TwistMsg
from accompany_gym.deploy.bag import TopicConfig
from accompany_gym.deploy.ros2 import require_local_discovery

REPO = Path(__file__).resolve().parents[1]


def _stamp(t_s: float) -> Time:
    ns = int(round(t_s * 1e9))
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


@dataclass
class Sent:
    """What the peer published: (steady time, kind, the reading it came from, header stamp)."""

    t_s: float
    kind: str
    reading: Any
    stamp_s: float


@dataclass
class Peer:
    """A node on its own rclpy context: publishers for the robot's sensors, a subscription to
    ``cmd_vel`` (reliable, deep queue) spun in a background thread."""

    topics: TopicConfig = field(default_factory=TopicConfig)
    scan_qos: str = "reliable"
    sent: list[Sent] = field(default_factory=list)
    commands: list[tuple[float, float, float]] = field(default_factory=list)  # (t, v, w)

    def __post_init__(self) -> None:
        require_local_discovery()
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx)
        self.node = rclpy.create_node("accompany_gym_test_peer", context=self.ctx)
        reliable = rclpy_qos.QoSProfile(depth=50)
        best_effort = rclpy_qos.QoSProfile(
            depth=50, reliability=rclpy_qos.ReliabilityPolicy.BEST_EFFORT
        )
        t = self.topics
        n = self.node
        self.pub_scan = n.create_publisher(
            LaserScan, t.scan, reliable if self.scan_qos == "reliable" else best_effort
        )
        self.pub_pose = n.create_publisher(PoseStamped, t.emtm_pose, reliable)
        self.pub_status = n.create_publisher(DiagnosticArray, t.emtm_status, reliable)
        self.pub_odom = n.create_publisher(Odometry, t.odom, reliable)
        self._lock = threading.Lock()
        n.create_subscription(Twist, t.cmd_vel, self._on_cmd, rclpy_qos.QoSProfile(depth=1000))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(n)
        self._spin = threading.Thread(target=self._spin_loop, daemon=True)
        self._stop = False
        self._spin.start()

    def _spin_loop(self) -> None:
        while not self._stop and self.ctx.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _on_cmd(self, msg: Twist) -> None:
        with self._lock:
            self.commands.append((time.monotonic(), float(msg.linear.x), float(msg.angular.z)))

    def ros_now(self) -> float:
        return float(self.node.get_clock().now().nanoseconds) * 1e-9

    def wait_for_node(self, node: DeployNode, timeout_s: float = 60.0, scans: bool = True) -> None:
        """Until ``node`` says it is up and its subscriptions are matched (``scans=False``: all
        but the scan one, for a QoS mismatch)."""
        t_end = time.monotonic() + timeout_s
        while time.monotonic() < t_end:
            if node.proc.poll() is not None:
                raise RuntimeError(f"the deploy node exited: {node.stderr()[-2000:]}")
            if (
                node.ready()
                and (not scans or self.pub_scan.get_subscription_count() > 0)
                and self.pub_odom.get_subscription_count() > 0
                and self.pub_pose.get_subscription_count() > 0
            ):
                time.sleep(0.3)  # let discovery settle on both sides
                return
            time.sleep(0.05)
        raise TimeoutError(f"the deploy node did not come up: {node.stderr()[-2000:]}")

    # ------------------------------------------------------------------ publishing

    def publish(self, reading: Any, stamp_shift_s: float = 0.0) -> None:
        """One reading as its ROS message(s), stamped now minus its latency (plus a shift)."""
        now = self.ros_now()
        t = self.topics
        if isinstance(reading, ScanMsg):
            stamp = now - reading.latency_s + stamp_shift_s
            m = LaserScan()
            m.header.stamp = _stamp(stamp)
            m.header.frame_id = t.scan_frame
            n = len(reading.ranges)
            m.angle_min = float(reading.angle_min_rad)
            m.angle_increment = float(reading.angle_increment_rad)
            m.angle_max = float(reading.angle_min_rad + (n - 1) * reading.angle_increment_rad)
            m.range_min = float(reading.range_min_m)
            m.range_max = float(reading.range_max_m)
            m.ranges = np.asarray(reading.ranges, dtype=np.float32).tolist()
            self.pub_scan.publish(m)
            kind = "scan"
        elif isinstance(reading, EmtmPacket):
            stamp = now - reading.latency_s + stamp_shift_s
            status = DiagnosticArray()
            status.header.stamp = _stamp(stamp)
            status.header.frame_id = t.emtm_frame
            name = reading.status or ("tracking" if reading.tracking else "lost")
            status.status = [
                DiagnosticStatus(
                    name="emtm",
                    message=name,
                    values=[
                        KeyValue(key="status", value=name),
                        KeyValue(key="quality", value=repr(float(reading.quality))),
                    ],
                )
            ]
            self.pub_status.publish(status)
            if name != "lost":
                pose = PoseStamped()
                pose.header.stamp = _stamp(stamp)
                pose.header.frame_id = t.emtm_frame
                x, y, z = reading.position_m
                pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = x, y, z
                qx, qy, qz, qw = reading.quaternion_xyzw
                o = pose.pose.orientation
                o.x, o.y, o.z, o.w = qx, qy, qz, qw
                self.pub_pose.publish(pose)
            kind = "emtm"
        elif isinstance(reading, TwistMsg):
            stamp = now + stamp_shift_s
            m = Odometry()
            m.header.stamp = _stamp(stamp)
            m.header.frame_id = t.odom_frame
            m.child_frame_id = t.base_frame
            m.twist.twist.linear.x = float(reading.v_mps)
            m.twist.twist.angular.z = float(reading.w_radps)
            self.pub_odom.publish(m)
            kind = "odom"
        else:
            raise TypeError(type(reading).__name__)
        self.sent.append(Sent(time.monotonic(), kind, reading, stamp))

    def play(
        self,
        readings: list[tuple[float, Any]],
        change: Callable[[float, Any], tuple[Any, float] | None] | None = None,
    ) -> float:
        """Publishes each (time, reading) at its time from now on the steady clock;
        ``change(t, reading)`` may return None (drop it) or ``(reading, stamp_shift_s)``.
        Returns the steady time the session started."""
        t0 = time.monotonic()
        for t, r in readings:
            delay = t0 + t - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            shift = 0.0
            if change is not None:
                got = change(t, r)
                if got is None:
                    continue
                r, shift = got
            self.publish(r, shift)
        return t0

    def commands_after(self, t_s: float) -> list[tuple[float, float, float]]:
        with self._lock:
            return [c for c in self.commands if c[0] >= t_s]

    def close(self) -> None:
        self._stop = True
        self._spin.join(timeout=2.0)
        self.executor.shutdown()
        self.node.destroy_node()
        rclpy.shutdown(context=self.ctx)


@dataclass
class DeployNode:
    """``python -m accompany_gym.deploy run --config CONFIG`` in a subprocess."""

    config: dict[str, Any]
    workdir: Path
    duration_s: float | None = None
    ros_args: list[str] = field(default_factory=list)

    def __post_init__(self) -> None:
        require_local_discovery()
        self.config = {**self.config, "log_dir": str(self.workdir / "logs")}
        path = self.workdir / "deploy.json"
        path.write_text(json.dumps(self.config))
        cmd = [sys.executable, "-m", "accompany_gym.deploy", "run", "--config", str(path)]
        if self.duration_s is not None:
            cmd += ["--duration", str(self.duration_s)]
        cmd += self.ros_args
        self.out = open(self.workdir / "node.out", "w")  # closed in wait()
        self.err = open(self.workdir / "node.err", "w")
        env = {**os.environ, "PYTHONPATH": str(REPO)}
        self.proc = subprocess.Popen(cmd, stdout=self.out, stderr=self.err, env=env, cwd=self.workdir)

    def wait(self, timeout_s: float = 60.0) -> int:
        try:
            rc = self.proc.wait(timeout=timeout_s)
        finally:
            if self.proc.poll() is None:
                self.proc.kill()
                self.proc.wait()
            self.out.close()
            self.err.close()
        return rc

    def ready(self) -> bool:
        """The node printed its start line (its subscriptions exist)."""
        self.out.flush()
        return "cmd_vel" in (self.workdir / "node.out").read_text()

    def stderr(self) -> str:
        return (self.workdir / "node.err").read_text()

    def log_path(self) -> Path:
        logs = sorted((self.workdir / "logs").glob("deploy_*.jsonl"))
        assert logs, f"the node wrote no log; its stderr: {self.stderr()[-2000:]}"
        return logs[-1]


def first(values: Iterable[tuple[float, float, float]], pred: Callable[[float, float], bool]) -> float:
    """The time of the first command (t, v, w) with pred(v, w) (inf if none)."""
    for t, v, w in values:
        if pred(v, w):
            return t
    return math.inf
