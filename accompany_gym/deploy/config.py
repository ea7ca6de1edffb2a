"""The deployment config (``python -m accompany_gym.deploy run --config FILE``).

A JSON (or YAML) file with these keys, all optional; unknown keys are refused with the list
of allowed ones::

    {
      "env_id": "SideBySide-v0",          # the robot, formation and sensor layout the
      "env_overrides": {},                 #   policy runs with (as in gym.make)
      "policy": "mpc",                     # a make_policy name or a bundle path (.npz)
      "rate_hz": 30.0,
      "transport": "ros2",                 # "ros2" (rclpy) or "direct" (no ROS)
      "topics": {...},                     # TopicConfig
      "ros2": {...},                       # Ros2Config: node name, QoS
      "emtm": {...},                       # DeployEmtmConfig: extrinsics, units, gates
      "lidar": {...},                      # DeployLidarConfig: scanner mount
      "safety": {...},                     # SafetyConfig: limits, zones, watchdogs
      "direct": {"lidar": "pkg.mod:make_lidar", "odom": "pkg.mod:make_odom",
                 "actuator": "pkg.mod:make_base"},
      "log_dir": "deploy_logs", "log_observations": true, "duration_s": 0
    }

With ``"transport": "direct"`` the EMTM is read over USB (:class:`AmfitrackSource`) and the
LiDAR, odometry and wheels come from the factories named in ``direct`` (import paths of your
drivers' adapters, each called with the DeployConfig; they return objects with
``poll(now_s)`` or ``send(v_mps, w_radps)``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from accompany_gym.config import EnvConfig
from accompany_gym.config_base import ConfigBase, ConfigError, _choice, _positive
from accompany_gym.deploy.bag import TopicConfig
from accompany_gym.deploy.emtm import DeployEmtmConfig
from accompany_gym.deploy.lidar import DeployLidarConfig
from accompany_gym.deploy.safety import SafetyConfig
from accompany_gym.scenarios import config_for_id

QOS_PROFILES = ("sensor_data", "reliable", "best_effort")


@dataclass(frozen=True)
class Ros2Config(ConfigBase):
    """The rclpy node's own settings (``"transport": "ros2"``). Each is also a ROS parameter of
    the node, as are the topics, the frames and ``rate_hz`` (see docs/deployment.md).

    Args:
        node_name: the node's name.
        sensor_qos: the subscriptions' QoS: "sensor_data" (best effort, depth 5: accepts both
            best-effort and reliable publishers), "reliable" (refuses best-effort
            publishers: nothing arrives and the node says so) or "best_effort".
        cmd_vel_qos: the ``cmd_vel`` publisher's QoS ("reliable" reaches every subscriber).
        depth: history depth of every queue.
    """

    node_name: str = "accompany_gym_deploy"
    sensor_qos: str = "sensor_data"
    cmd_vel_qos: str = "reliable"
    depth: int = 10

    def __post_init__(self) -> None:
        _choice(self, "sensor_qos", QOS_PROFILES)
        _choice(self, "cmd_vel_qos", QOS_PROFILES)
        if not 1 <= self.depth <= 1000:
            raise ConfigError(f"Ros2Config.depth must be in [1, 1000], got {self.depth}")
        if not self.node_name or not self.node_name.replace("_", "a").isalnum():
            raise ConfigError(
                f"Ros2Config.node_name must be letters, digits and underscores, got {self.node_name!r}"
            )


@dataclass(frozen=True)
class DeployConfig(ConfigBase):
    env_id: str = "SideBySide-v0"
    env_overrides: dict[str, Any] = field(default_factory=dict)
    policy: str = "mpc"
    rate_hz: float = 30.0
    transport: str = "ros2"
    topics: TopicConfig = field(default_factory=TopicConfig)
    ros2: Ros2Config = field(default_factory=Ros2Config)
    emtm: DeployEmtmConfig = field(default_factory=DeployEmtmConfig)
    lidar: DeployLidarConfig = field(default_factory=DeployLidarConfig)
    safety: SafetyConfig = field(default_factory=SafetyConfig)
    direct: dict[str, str] = field(default_factory=dict)
    log_dir: str = "deploy_logs"
    log_observations: bool = True
    #: Stop after this long [s]; 0 runs until Ctrl-C.
    duration_s: float = 0.0

    def __post_init__(self) -> None:
        _positive(self, "rate_hz")
        _choice(self, "transport", ("ros2", "direct"))
        config_for_id(self.env_id, self.env_overrides)  # an unknown id or override fails here
        unknown = set(self.direct) - {"lidar", "odom", "actuator"}
        if unknown:
            raise ConfigError(
                f"DeployConfig.direct: unknown key(s) {sorted(unknown)}; allowed: lidar, odom, actuator"
            )

    @classmethod
    def load(cls, path: str | Path) -> DeployConfig:
        p = Path(path)
        if not p.exists():
            raise FileNotFoundError(f"no deploy config at {str(p)!r}")
        try:
            text = p.read_text(encoding="utf-8")
        except UnicodeDecodeError as exc:
            raise ConfigError(f"{p}: not a UTF-8 text file ({exc.reason})") from exc
        if p.suffix in (".yaml", ".yml"):
            try:
                import yaml
            except ImportError as exc:
                raise ConfigError(
                    f"{p}: YAML configs need PyYAML (pip install 'accompany-gym[deploy]'), or "
                    "write the config as JSON"
                ) from exc
            try:
                data = yaml.safe_load(text)
            except yaml.YAMLError as exc:
                raise ConfigError(f"{p}: not valid YAML ({exc})") from exc
        else:
            try:
                data = json.loads(text)
            except json.JSONDecodeError as exc:
                raise ConfigError(f"{p}: not valid JSON ({exc})") from exc
        if not isinstance(data, dict):
            raise ConfigError(
                f"{p}: a deploy config is a mapping of settings, got {type(data).__name__} "
                f"{data!r}; write {{}} for all the defaults"
            )
        return cls.from_dict(data)

    def env_config(self) -> EnvConfig:
        return env_config_for(self.env_id, self.env_overrides)


def env_config_for(env_id: str, overrides: dict[str, Any] | None = None) -> EnvConfig:
    """The EnvConfig that ``gym.make(env_id, **overrides)`` would use (no simulator is built)."""
    return config_for_id(env_id, overrides)

