"""Readings -> the env's observation, through the code the simulator uses.

:class:`ObservationPipeline` keeps the newest reading of each sensor and builds the
observation with :func:`accompany_gym.observation.sensor_observation`, the function the env
calls, from the same types (:class:`~accompany_gym.sensors.emtm.EmtmReading`, encoded scan
ranges, the odometry twist). All times are on the run loop's steady clock.

Clock checks: a reading whose latency (arrival minus its stamp) is negative or longer than
``max_latency_s`` means the sender's or the receiver's wall clock jumped; its configured
latency is used instead and, at the first such reading after normal ones (and when normal
readings return), the filters are re-baselined: the EMTM gate is reset and
:attr:`rebaselined` tells the run loop to reset the policy's own perception.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np

from accompany_gym.config import EnvConfig
from accompany_gym.deploy.emtm import DeployEmtmConfig, EmtmStream
from accompany_gym.deploy.lidar import DeployLidarConfig, ScanAdapter, scan_fault
from accompany_gym.deploy.messages import EmtmPacket, ScanMsg, TwistMsg
from accompany_gym.deploy.safety import Health
from accompany_gym.observation import ObservationLayout, sensor_observation
from accompany_gym.sensors.emtm import TRACKING

Reading = EmtmPacket | ScanMsg | TwistMsg

#: Longer sensor latencies than this mean a clock jumped [s].
MAX_LATENCY_S = 0.5


class ObservationPipeline:
    """Builds observations for a policy trained on ``env_cfg`` from real readings."""

    def __init__(
        self,
        env_cfg: EnvConfig,
        emtm: DeployEmtmConfig | None = None,
        lidar: DeployLidarConfig | None = None,
    ) -> None:
        self.env_cfg = env_cfg
        self.layout = ObservationLayout.from_config(env_cfg)
        if self.layout.privileged:
            raise ValueError(
                "a deployed policy only has the robot's sensors: use an env config with "
                "observation='sensors' (the privileged layout needs the simulator's truth)"
            )
        self.emtm_cfg = emtm or DeployEmtmConfig()
        self.lidar_cfg = lidar or DeployLidarConfig()
        self.emtm = EmtmStream(self.emtm_cfg, env_cfg.emtm)
        self.scans = ScanAdapter(env_cfg.lidar, self.lidar_cfg)
        self.reset()

    def reset(self) -> None:
        self.emtm.reset()
        self.scan_obs: np.ndarray | None = None
        self.scan_sample_s = -math.inf
        self.scan_arrival_s = -math.inf
        self.odom: tuple[float, float] = (0.0, 0.0)
        self.odom_arrival_s = -math.inf
        #: Why the newest scan was refused (None: it was fine); see deploy.lidar.scan_fault.
        self.scan_fault: str | None = None
        self.clock_anomalies = 0
        self._anomalous = False
        self.rebaselined = False
        self.rejected: list[tuple[float, str]] = []

    # ------------------------------------------------------------------ input

    def _latency(self, reading: EmtmPacket | ScanMsg, nominal: float) -> EmtmPacket | ScanMsg:
        lat = reading.latency_s
        bad = not (math.isfinite(lat) and 0.0 <= lat <= MAX_LATENCY_S)
        if bad != self._anomalous:
            self._anomalous = bad
            self.rebaselined = True
            self.emtm.reset()
        if bad:
            self.clock_anomalies += 1
            return replace(reading, latency_s=nominal)
        return reading

    def push(self, reading: Reading) -> None:
        if isinstance(reading, TwistMsg):
            if math.isfinite(reading.v_mps) and math.isfinite(reading.w_radps):
                self.odom = (reading.v_mps, reading.w_radps)
                self.odom_arrival_s = reading.arrival_s
            return
        if isinstance(reading, ScanMsg):
            scan = self._latency(reading, self.lidar_cfg.latency_s)
            assert isinstance(scan, ScanMsg)
            if scan.sample_s < self.scan_sample_s:
                self.rejected.append((scan.arrival_s, "scan out of order"))
                return
            why = scan_fault(scan, self.lidar_cfg.max_invalid_fraction)
            if why is not None:  # like no scan at all: the policy keeps the last good one
                self.scan_fault = why
                self.rejected.append((scan.arrival_s, f"scan refused: {why}"))
                return
            self.scan_fault = None
            self.scan_obs = self.scans.adapt(scan)
            self.scan_sample_s = scan.sample_s
            self.scan_arrival_s = scan.arrival_s
            return
        if isinstance(reading, EmtmPacket):
            packet = self._latency(reading, self.emtm_cfg.latency_s)
            assert isinstance(packet, EmtmPacket)
            why = self.emtm.push(packet)
            if why is not None:
                self.rejected.append((packet.arrival_s, why))
            return
        raise TypeError(
            f"unknown reading {type(reading).__name__}; expected EmtmPacket, ScanMsg or TwistMsg"
        )

    def push_all(self, readings: list[Reading]) -> None:
        for r in readings:
            self.push(r)

    # ------------------------------------------------------------------ output

    @property
    def ready(self) -> bool:
        """A scan and an odometry message have arrived (the EMTM may still be searching)."""
        return self.scan_obs is not None and self.odom_arrival_s > -math.inf

    def observation(self, now_s: float) -> dict[str, np.ndarray]:
        """The sensor observation at ``now_s`` (call when :attr:`ready`)."""
        if self.scan_obs is None:
            raise RuntimeError("no scan yet: wait until ObservationPipeline.ready")
        return sensor_observation(
            self.layout,
            self.emtm.latest,
            self.emtm.last_valid,
            self.scan_obs,
            self.scan_sample_s,
            self.odom,
            now_s,
        )

    def health(self, now_s: float) -> Health:
        e = self.emtm
        latest = e.latest
        fresh_xy = None
        if e.last_valid is not None and now_s - e.last_valid_arrival_s <= 1.0:
            fresh_xy = (e.last_valid.x_m, e.last_valid.y_m)
        period = 1.0 / self.env_cfg.emtm.rate_hz
        uncertain = (
            latest is None
            or latest.status != TRACKING
            or now_s - e.last_valid_arrival_s > 1.5 * period
        )
        return Health(
            emtm_age_s=now_s - e.last_valid_arrival_s,
            emtm_uncertain=uncertain,
            lidar_age_s=now_s - self.scan_arrival_s,
            odom_age_s=now_s - self.odom_arrival_s,
            person_xy_m=fresh_xy,
            lidar_fault=self.scan_fault,
            scan_age_s=max(now_s - self.scan_sample_s, 0.0),
            odom_twist=self.odom,
        )
