"""Sensor models: EMTM (person pose), LiDAR (scan) and wheel odometry."""

from accompany_gym.sensors.emtm import (
    LOST,
    STATUS_NAMES,
    TRACKING,
    UNCERTAIN,
    EmtmReading,
    EmtmSensor,
)
from accompany_gym.sensors.lidar import LidarScan, LidarSensor, RayCaster, beam_angles
from accompany_gym.sensors.odometry import Odometry

__all__ = [
    "LOST",
    "STATUS_NAMES",
    "TRACKING",
    "UNCERTAIN",
    "EmtmReading",
    "EmtmSensor",
    "LidarScan",
    "LidarSensor",
    "Odometry",
    "RayCaster",
    "beam_angles",
]
