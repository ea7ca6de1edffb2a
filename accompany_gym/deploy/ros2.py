"""ROS 2 adapter: subscriptions -> readings, the run loop on a timer, ``cmd_vel`` out.

:class:`RosInbox` holds the message handling as plain methods (tested without ROS): each
callback stamps the message with the steady clock at arrival and its latency (the node's ROS
clock at arrival minus the header stamp), and queues the reading; the run loop polls it.
:func:`spin` builds an ``rclpy`` node around a :class:`DeployRunner`; rclpy is imported only
there (it comes with a ROS 2 installation, not from PyPI).
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Callable
from typing import Any

from accompany_gym.deploy.bag import TopicConfig
from accompany_gym.deploy.emtm import DeployEmtmConfig
from accompany_gym.deploy.lidar import DeployLidarConfig
from accompany_gym.deploy.messages import (
    emtm_from_ros_pose,
    emtm_status_from_ros,
    lost_emtm_packet,
    scan_from_ros,
    stamp_seconds,
    twist_from_ros,
)
from accompany_gym.deploy.pipeline import Reading


class RosInbox:
    """Thread-safe queue of readings from ROS callbacks (a Source for the run loop).

    Args:
        ros_now: the node's ROS clock in seconds (to measure latency against header stamps).
        steady: the run loop's steady clock.
    """

    def __init__(
        self,
        ros_now: Callable[[], float],
        steady: Callable[[], float] = time.monotonic,
        emtm: DeployEmtmConfig | None = None,
        lidar: DeployLidarConfig | None = None,
    ) -> None:
        self.ros_now = ros_now
        self.steady = steady
        self.emtm_cfg = emtm or DeployEmtmConfig()
        self.lidar_cfg = lidar or DeployLidarConfig()
        self._lock = threading.Lock()
        self._queue: list[Reading] = []
        self._status: dict[float, tuple[str, float]] = {}

    def _latency(self, header: Any, fallback: float) -> float:
        try:
            lat = self.ros_now() - stamp_seconds(header.stamp)
        except (AttributeError, TypeError, ValueError):
            return fallback
        return lat if math.isfinite(lat) else fallback

    def _put(self, r: Reading) -> None:
        with self._lock:
            self._queue.append(r)

    def on_scan(self, msg: Any) -> None:
        self._put(
            scan_from_ros(msg, self.steady(), self._latency(msg.header, self.lidar_cfg.latency_s))
        )

    def on_emtm_status(self, msg: Any) -> None:
        """``diagnostic_msgs/DiagnosticArray`` with ``status`` and ``quality`` values."""
        parsed = emtm_status_from_ros(msg)
        if parsed is None:
            return
        if parsed[0] == "lost":
            lat = self._latency(msg.header, self.emtm_cfg.latency_s)
            self._put(lost_emtm_packet(self.steady(), lat))
            return
        stamp = stamp_seconds(msg.header.stamp)
        with self._lock:
            self._status[stamp] = parsed
            if len(self._status) > 64:
                self._status.pop(next(iter(self._status)))

    def on_emtm_pose(self, msg: Any) -> None:
        """``geometry_msgs/PoseStamped``: the receiver in the transmitter frame [m]."""
        stamp = stamp_seconds(msg.header.stamp)
        with self._lock:
            status, quality = self._status.pop(stamp, (None, math.nan))
        lat = self._latency(msg.header, self.emtm_cfg.latency_s)
        self._put(emtm_from_ros_pose(msg, self.steady(), lat, status, quality))

    def on_odom(self, msg: Any) -> None:
        self._put(twist_from_ros(msg, self.steady()))

    def poll(self, now_s: float) -> list[Reading]:
        with self._lock:
            out, self._queue = self._queue, []
        return out


def twist_fields(v_mps: float, w_radps: float) -> dict[str, dict[str, float]]:
    """The ``geometry_msgs/Twist`` fields of a command (plain, for any message class)."""
    return {
        "linear": {"x": float(v_mps), "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": float(w_radps)},
    }


def spin(
    runner_factory: Callable[[RosInbox, Any], Any],
    topics: TopicConfig,
    rate_hz: float,
    emtm: DeployEmtmConfig,
    lidar: DeployLidarConfig,
    duration_s: float = 0.0,
) -> None:
    """Runs the loop inside an rclpy node until Ctrl-C (or ``duration_s``).

    ``runner_factory(inbox, actuator)`` returns the DeployRunner; the actuator publishes
    ``cmd_vel``.
    """
    try:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy.node import Node
        from rclpy.qos import qos_profile_sensor_data
        from sensor_msgs.msg import LaserScan
    except ImportError as exc:
        raise ImportError(
            "transport 'ros2' needs rclpy: source your ROS 2 installation (e.g. "
            "'source /opt/ros/humble/setup.bash') or use transport 'direct'"
        ) from exc

    rclpy.init()
    node = Node("accompany_gym_deploy")

    def ros_now() -> float:
        return node.get_clock().now().nanoseconds * 1e-9

    inbox = RosInbox(ros_now, time.monotonic, emtm, lidar)
    node.create_subscription(LaserScan, topics.scan, inbox.on_scan, qos_profile_sensor_data)
    node.create_subscription(
        PoseStamped, topics.emtm_pose, inbox.on_emtm_pose, qos_profile_sensor_data
    )
    node.create_subscription(
        DiagnosticArray, topics.emtm_status, inbox.on_emtm_status, qos_profile_sensor_data
    )
    node.create_subscription(Odometry, topics.odom, inbox.on_odom, qos_profile_sensor_data)
    pub = node.create_publisher(Twist, topics.cmd_vel, 10)

    class _Publisher:
        def send(self, v_mps: float, w_radps: float) -> None:
            msg = Twist()
            msg.linear.x = float(v_mps)
            msg.angular.z = float(w_radps)
            pub.publish(msg)

    runner = runner_factory(inbox, _Publisher())
    # Wait for the first scan and odometry (a scan layout mismatch raises here, before any
    # motion); the callbacks run inside spin_once.
    runner.start(sleep=lambda dt: rclpy.spin_once(node, timeout_sec=dt))
    t_end = math.inf if duration_s <= 0 else time.monotonic() + duration_s
    timer = node.create_timer(1.0 / rate_hz, lambda: runner.tick())
    try:
        while rclpy.ok() and time.monotonic() < t_end:
            rclpy.spin_once(node, timeout_sec=0.1)
    except KeyboardInterrupt:
        pass
    finally:
        node.destroy_timer(timer)  # no more ticks: the ramp below is the last command stream
        runner.ramp_down(time.sleep)
        runner.close()
        if runner.log is not None:
            runner.log.close()
        node.destroy_node()
        rclpy.shutdown()
