"""Deployment: any policy on the real robot's EMTM, LiDAR and odometry, behind a safety layer.

* :mod:`~accompany_gym.deploy.messages` readings (and ROS message conversions);
* :mod:`~accompany_gym.deploy.emtm`, :mod:`~accompany_gym.deploy.lidar` the sensor sources;
* :mod:`~accompany_gym.deploy.pipeline` readings -> the env's observation (the simulator's code);
* :mod:`~accompany_gym.deploy.safety` the safety layer;
* :mod:`~accompany_gym.deploy.runner` the run loop; :mod:`~accompany_gym.deploy.log` its log;
* :mod:`~accompany_gym.deploy.bag`, :mod:`~accompany_gym.deploy.sim`,
  :mod:`~accompany_gym.deploy.replay` ROS bags, ``record-sim`` and shadow-mode replay;
* :mod:`~accompany_gym.deploy.ros2` the ROS 2 node (needs rclpy);
* ``python -m accompany_gym.deploy`` the command line.

Nothing here imports ROS, rosbags or the AmfiTrack libraries until it is used.
"""

from accompany_gym.deploy.emtm import AmfitrackSource, DeployEmtmConfig, EmtmConverter, EmtmStream
from accompany_gym.deploy.lidar import DeployLidarConfig, ScanAdapter, ScanLayoutError
from accompany_gym.deploy.messages import EmtmPacket, ScanMsg, TwistMsg
from accompany_gym.deploy.pipeline import ObservationPipeline
from accompany_gym.deploy.runner import DeployRunner, NullActuator, TickResult
from accompany_gym.deploy.safety import Health, SafeCommand, SafetyConfig, SafetyLayer

__all__ = [
    "AmfitrackSource",
    "DeployEmtmConfig",
    "DeployLidarConfig",
    "DeployRunner",
    "EmtmConverter",
    "EmtmPacket",
    "EmtmStream",
    "Health",
    "NullActuator",
    "ObservationPipeline",
    "SafeCommand",
    "SafetyConfig",
    "SafetyLayer",
    "ScanAdapter",
    "ScanLayoutError",
    "ScanMsg",
    "TickResult",
    "TwistMsg",
]
