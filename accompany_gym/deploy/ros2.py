"""ROS 2 adapter: subscriptions -> readings, the run loop on a timer, ``cmd_vel`` out.

:class:`RosInbox` holds the message handling as plain methods (tested without ROS): each
callback stamps the message with the steady clock at arrival and its latency (the node's ROS
clock at arrival minus the header stamp), and queues the reading; the run loop polls it.
:func:`spin` builds an ``rclpy`` node around a :class:`DeployRunner`; rclpy is imported only
there (from a ROS 2 installation, or the ROS 2 Jazzy wheels of the ``[ros2]`` extra).
"""

from __future__ import annotations

import math
import os
import sys
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

from accompany_gym.config_base import merge_mappings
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

#: How long an EMTM pose waits for the status message of its stamp [s] (both are published
#: together; over DDS they come on two topics, in either order, a few ms apart).
PAIR_WAIT_S = 0.01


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
        self._poses: dict[float, tuple[Any, float, float]] = {}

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
        """``diagnostic_msgs/DiagnosticArray`` with ``status`` and ``quality`` values, paired
        with the pose of the same header stamp, whichever of the two arrives first."""
        parsed = emtm_status_from_ros(msg)
        if parsed is None:
            return
        if parsed[0] == "lost":
            lat = self._latency(msg.header, self.emtm_cfg.latency_s)
            self._put(lost_emtm_packet(self.steady(), lat))
            return
        stamp = stamp_seconds(msg.header.stamp)
        with self._lock:
            waiting = self._poses.pop(stamp, None)
            if waiting is None:
                self._status[stamp] = parsed
                if len(self._status) > 64:
                    self._status.pop(next(iter(self._status)))
                return
        pose, arrival, lat = waiting
        self._put(emtm_from_ros_pose(pose, arrival, lat, *parsed))

    def on_emtm_pose(self, msg: Any) -> None:
        """``geometry_msgs/PoseStamped``: the receiver in the transmitter frame [m]. Without
        its status yet, it waits up to :data:`PAIR_WAIT_S` for it (the two topics arrive in
        any order), then goes on without."""
        stamp = stamp_seconds(msg.header.stamp)
        lat = self._latency(msg.header, self.emtm_cfg.latency_s)
        arrival = self.steady()
        with self._lock:
            paired = self._status.pop(stamp, None)
            if paired is None:
                self._poses[stamp] = (msg, arrival, lat)
                return
        self._put(emtm_from_ros_pose(msg, arrival, lat, *paired))

    def on_odom(self, msg: Any) -> None:
        self._put(twist_from_ros(msg, self.steady()))

    def poll(self, now_s: float) -> list[Reading]:
        with self._lock:
            # Poses whose status did not come within PAIR_WAIT_S go on without one.
            late = [k for k, (_, arrival, _) in self._poses.items() if now_s - arrival >= PAIR_WAIT_S]
            for k in late:
                pose, arrival, lat = self._poses.pop(k)
                self._queue.append(emtm_from_ros_pose(pose, arrival, lat))
            out, self._queue = self._queue, []
        return out


def twist_fields(v_mps: float, w_radps: float) -> dict[str, dict[str, float]]:
    """The ``geometry_msgs/Twist`` fields of a command (plain, for any message class)."""
    return {
        "linear": {"x": float(v_mps), "y": 0.0, "z": 0.0},
        "angular": {"x": 0.0, "y": 0.0, "z": float(w_radps)},
    }


def discovery_is_local(env: Mapping[str, str] | None = None) -> bool:
    """Whether DDS discovery stays on this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``,
    or ``ROS_LOCALHOST_ONLY=1`` before Jazzy)."""
    env = os.environ if env is None else env
    return (
        env.get("ROS_AUTOMATIC_DISCOVERY_RANGE", "").upper() == "LOCALHOST"
        or env.get("ROS_LOCALHOST_ONLY", "") == "1"
    )


def require_local_discovery(env: Mapping[str, str] | None = None) -> None:
    """Raises unless DDS discovery is limited to this machine (tests, CI, a bench setup)."""
    if not discovery_is_local(env):
        raise RuntimeError(
            "refusing to start a ROS 2 node: DDS discovery is not limited to this machine; set "
            "ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (ROS_LOCALHOST_ONLY=1 before Jazzy)"
        )


#: ROS parameter name -> the deploy config field it sets (dotted path).
PARAMETERS = {
    "scan_topic": "topics.scan",
    "emtm_pose_topic": "topics.emtm_pose",
    "emtm_status_topic": "topics.emtm_status",
    "odom_topic": "topics.odom",
    "cmd_vel_topic": "topics.cmd_vel",
    "scan_frame": "topics.scan_frame",
    "emtm_frame": "topics.emtm_frame",
    "odom_frame": "topics.odom_frame",
    "base_frame": "topics.base_frame",
    "rate_hz": "rate_hz",
    "sensor_qos": "ros2.sensor_qos",
    "cmd_vel_qos": "ros2.cmd_vel_qos",
    "qos_depth": "ros2.depth",
}


def _get(cfg: Any, dotted: str) -> Any:
    for part in dotted.split("."):
        cfg = getattr(cfg, part)
    return cfg


def _nest(dotted: str, value: Any) -> dict[str, Any]:
    head, _, rest = dotted.partition(".")
    return {head: _nest(rest, value) if rest else value}


def _qos(rclpy_qos: Any, name: str, depth: int) -> Any:
    if name == "sensor_data":
        profile = rclpy_qos.qos_profile_sensor_data
        return rclpy_qos.QoSProfile(
            depth=depth, reliability=profile.reliability, durability=profile.durability,
            history=profile.history,
        )
    rel = rclpy_qos.ReliabilityPolicy
    return rclpy_qos.QoSProfile(
        depth=depth, reliability=rel.RELIABLE if name == "reliable" else rel.BEST_EFFORT
    )


def spin(
    runner_factory: Callable[[RosInbox, Any, Any], Any],
    dcfg: Any,
    duration_s: float = 0.0,
    ros_args: Sequence[str] = (),
) -> None:
    """Runs the loop inside an rclpy node until Ctrl-C (or ``duration_s``).

    ``dcfg`` is the :class:`~accompany_gym.deploy.config.DeployConfig`; every entry of
    :data:`PARAMETERS` is also a ROS parameter of the node (its default the config's value;
    ``--ros-args -p rate_hz:=20`` overrides it, checked like the config).
    ``runner_factory(inbox, actuator, cfg)`` returns the DeployRunner for the effective config
    ``cfg``; the actuator publishes ``cmd_vel``. A subscription or the publisher meeting a peer
    with incompatible QoS says so on stderr (nothing would ever arrive).
    """
    try:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import PoseStamped, Twist
        from nav_msgs.msg import Odometry
        from rclpy import qos as rclpy_qos
        from rclpy.node import Node
        from sensor_msgs.msg import LaserScan
    except ImportError as exc:
        raise ImportError(
            "transport 'ros2' needs rclpy: pip install 'accompany-gym[ros2]' (ROS 2 Jazzy "
            "wheels, Python 3.11 on x86-64 Linux), or source your ROS 2 installation (e.g. "
            "'source /opt/ros/jazzy/setup.bash'), or use transport 'direct'"
        ) from exc
    try:  # Jazzy and later; Humble's name
        from rclpy.event_handler import PublisherEventCallbacks, SubscriptionEventCallbacks
    except ImportError:  # pragma: no cover - older distributions
        from rclpy.qos_event import (  # type: ignore[no-redef,unused-ignore]
            PublisherEventCallbacks,
            SubscriptionEventCallbacks,
        )

    rclpy.init(args=["accompany_gym_deploy", *ros_args] if ros_args else None)
    node = Node(dcfg.ros2.node_name)
    try:
        for name, dotted in PARAMETERS.items():
            node.declare_parameter(name, _get(dcfg, dotted))
        merged: dict[str, Any] = {}
        for name, dotted in PARAMETERS.items():
            value = node.get_parameter(name).value
            if value != _get(dcfg, dotted):
                merged = merge_mappings(merged, _nest(dotted, value))
        cfg = dcfg.merged(merged) if merged else dcfg
        topics = cfg.topics
        log = node.get_logger()

        def ros_now() -> float:
            return float(node.get_clock().now().nanoseconds) * 1e-9

        inbox = RosInbox(ros_now, time.monotonic, cfg.emtm, cfg.lidar)
        sensor_qos = _qos(rclpy_qos, cfg.ros2.sensor_qos, cfg.ros2.depth)
        warned: set[str] = set()

        def incompatible(topic: str, role: str) -> Callable[[Any], None]:
            def cb(event: Any) -> None:
                kind = getattr(event, "last_policy_kind", "?")
                msg = (
                    f"{role} on {topic}: incompatible QoS with a peer ({kind}); nothing will "
                    f"arrive. Match the peer's QoS (ros2.sensor_qos = 'sensor_data' accepts "
                    f"best-effort and reliable publishers)"
                )
                log.error(msg)
                print(f"accompany_gym_deploy: {msg}", file=sys.stderr, flush=True)

            return cb

        def checked(frame: str, topic: str, handler: Callable[[Any], None]) -> Callable[[Any], None]:
            def cb(msg: Any) -> None:
                got = getattr(getattr(msg, "header", None), "frame_id", frame)
                if got != frame and topic not in warned:
                    warned.add(topic)
                    log.warning(
                        f"{topic}: frame_id {got!r}, expected {frame!r} (the deploy config's "
                        "extrinsics are for that frame)"
                    )
                handler(msg)

            return cb

        for msg_type, topic, frame, handler in (
            (LaserScan, topics.scan, topics.scan_frame, inbox.on_scan),
            (PoseStamped, topics.emtm_pose, topics.emtm_frame, inbox.on_emtm_pose),
            (DiagnosticArray, topics.emtm_status, topics.emtm_frame, inbox.on_emtm_status),
            (Odometry, topics.odom, topics.odom_frame, inbox.on_odom),
        ):
            node.create_subscription(
                msg_type,
                topic,
                checked(frame, topic, handler),
                sensor_qos,
                event_callbacks=SubscriptionEventCallbacks(
                    incompatible_qos=incompatible(topic, "subscription")
                ),
            )
        pub = node.create_publisher(
            Twist,
            topics.cmd_vel,
            _qos(rclpy_qos, cfg.ros2.cmd_vel_qos, cfg.ros2.depth),
            event_callbacks=PublisherEventCallbacks(
                incompatible_qos=incompatible(topics.cmd_vel, "publisher")
            ),
        )

        class _Publisher:
            def send(self, v_mps: float, w_radps: float) -> None:
                msg = Twist()
                msg.linear.x = float(v_mps)
                msg.angular.z = float(w_radps)
                pub.publish(msg)

        local = "local" if discovery_is_local() else "network-wide"
        print(
            f"node {node.get_fully_qualified_name()}: {cfg.rate_hz:g} Hz, scan {topics.scan}, "
            f"odom {topics.odom}, EMTM {topics.emtm_pose} + {topics.emtm_status} "
            f"({cfg.ros2.sensor_qos}), cmd_vel {topics.cmd_vel} ({cfg.ros2.cmd_vel_qos}); "
            f"DDS discovery {local}",
            flush=True,
        )
        runner = runner_factory(inbox, _Publisher(), cfg)
        # Wait for the first scan and odometry (a scan layout mismatch raises here, before any
        # motion); the callbacks run inside spin_once.
        runner.start(sleep=lambda dt: rclpy.spin_once(node, timeout_sec=dt))
        t_end = math.inf if duration_s <= 0 else time.monotonic() + duration_s
        timer = node.create_timer(1.0 / cfg.rate_hz, lambda: runner.tick())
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
    finally:
        node.destroy_node()
        if rclpy.ok():
            rclpy.shutdown()


