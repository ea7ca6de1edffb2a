"""EMTM on the robot: device packets -> the same :class:`EmtmReading` the simulator makes.

Pipeline per packet (:class:`EmtmStream`):

1. drop repeats of the device frame counter;
2. :class:`EmtmConverter`: position units -> m, the receiver's yaw from its quaternion, the
   receiver->person extrinsic (the receiver is worn on the torso, not at the person's centre),
   the transmitter->robot extrinsic (the same ``transmitter_pose_robot`` the simulator uses),
   and the status: ``lost`` when the device is not tracking, the quality is below
   ``EmtmConfig.reject_quality`` (the env's sensor config: the simulator applies the same
   gate) or the range is implausible; ``uncertain`` when the quality is below
   ``uncertain_quality``, the metal distortion above ``max_metal_distortion`` or the range
   beyond ``uncertain_range_m``;
3. a plausibility gate: a sample that moved farther than ``max_relative_speed_mps`` allows
   since the last accepted one (a pose jump), or that sits mirrored through the transmitter
   (the EM hemisphere ambiguity), is rejected. After ``rebaseline_after_s`` without an
   accepted sample the next one is accepted as a new baseline.

Rejected samples become LOST readings (the observation's status says so and the pose keeps
the last accepted one), with the reason counted in :attr:`EmtmStream.rejections`.

:class:`AmfitrackSource` reads an AmfiTrack over USB through Amfitech's ``amfiprot`` and
``amfiprot-amfitrack`` packages (``pip install "accompany-gym[amfitrack]"``), imported only
when it is built.
"""

from __future__ import annotations

import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from accompany_gym.config import EmtmConfig
from accompany_gym.config_base import ConfigBase, ConfigError, _non_negative, _positive
from accompany_gym.deploy.messages import EmtmPacket, yaw_from_quaternion
from accompany_gym.geometry import compose_pose, relative_pose
from accompany_gym.sensors.emtm import LOST, STATUS_NAMES, TRACKING, UNCERTAIN, EmtmReading

#: AmfiTrack USB ids (Amfitech's examples).
AMFITRACK_VENDOR_ID = 0xC17
AMFITRACK_PRODUCT_ID = 0xD12


@dataclass(frozen=True)
class DeployEmtmConfig(ConfigBase):
    """How the real tracker's packets become readings (the geometry comes from EmtmConfig)."""

    #: The AmfiTrack's position unit in metres (amfiprot reports millimetres); ROS poses are
    #: in metres already.
    position_unit_m: float = 0.001
    #: The receiver's pose in the person's body frame (x forward, y left) [m, m, rad].
    receiver_pose_person: tuple[float, float, float] = (0.0, 0.0, 0.0)
    #: Latency used when the source has no sample stamp in the receiver's clock [s].
    latency_s: float = 0.02
    uncertain_quality: float = 0.5
    max_metal_distortion: float = 0.5
    #: Receiver height above/below the transmitter beyond this is implausible (axes/units) [m].
    max_abs_z_m: float = 1.5
    #: Fastest plausible relative motion person <-> robot; faster is a pose jump [m/s].
    max_relative_speed_mps: float = 5.0
    jump_margin_m: float = 0.15
    rebaseline_after_s: float = 1.0
    #: USB serial number of the AmfiTrack to open ("" = the first one found).
    usb_serial: str = ""

    def __post_init__(self) -> None:
        _positive(self, "position_unit_m", "max_abs_z_m", "max_relative_speed_mps")
        _non_negative(self, "latency_s", "jump_margin_m", "rebaseline_after_s")
        for name in ("uncertain_quality", "max_metal_distortion"):
            v = getattr(self, name)
            if not 0.0 <= v <= 1.0:
                raise ConfigError(f"DeployEmtmConfig.{name} must be in [0, 1], got {v}")


class EmtmConverter:
    """Device packet -> EmtmReading in the robot's base frame (no state)."""

    def __init__(self, cfg: DeployEmtmConfig, geometry: EmtmConfig) -> None:
        self.cfg = cfg
        self.geometry = geometry
        self._person_in_receiver = relative_pose((0.0, 0.0, 0.0), cfg.receiver_pose_person)

    def convert(self, p: EmtmPacket) -> tuple[EmtmReading, str | None]:
        """The reading and, for a LOST one, why (None when usable)."""
        cfg, geo = self.cfg, self.geometry
        t = p.sample_s
        lost = EmtmReading(0.0, 0.0, 0.0, LOST, 0.0, t)
        if p.status == "lost" or not p.tracking:
            return lost, "not tracking"
        values = (*p.position_m, *p.quaternion_xyzw)
        if not all(math.isfinite(v) for v in values):
            return lost, "non-finite pose"
        x, y, z = p.position_m
        try:
            yaw = yaw_from_quaternion(*p.quaternion_xyzw)
        except ValueError:
            return lost, "zero quaternion"
        r = math.hypot(x, y)
        if abs(z) > cfg.max_abs_z_m or r > geo.max_range_m + 1.0:
            return lost, "implausible position (check position_unit_m and the axes)"
        q = p.quality
        if math.isfinite(q) and q < geo.reject_quality:
            return lost, "quality too low"
        rx, ry, ryaw = compose_pose((x, y, yaw), self._person_in_receiver)
        px, py, pyaw = compose_pose(geo.transmitter_pose_robot, (rx, ry, ryaw))
        quality = min(max(q, 0.0), 1.0) if math.isfinite(q) else 1.0
        if p.status is not None:
            if p.status not in STATUS_NAMES:
                raise ValueError(f"EMTM status {p.status!r}; allowed: {', '.join(STATUS_NAMES)}")
            status = STATUS_NAMES.index(p.status)
        else:
            md = p.metal_distortion
            uncertain = (
                quality < cfg.uncertain_quality
                or (math.isfinite(md) and md > cfg.max_metal_distortion)
                or r > geo.uncertain_range_m
            )
            status = UNCERTAIN if uncertain else TRACKING
        return EmtmReading(px, py, pyaw, status, quality, t), None


class EmtmStream:
    """Newest and newest-valid EMTM readings, with the plausibility gate (see module doc)."""

    def __init__(self, cfg: DeployEmtmConfig, geometry: EmtmConfig) -> None:
        self.converter = EmtmConverter(cfg, geometry)
        self.cfg = cfg
        self.rejections: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        """Forgets everything (a re-baseline)."""
        self.latest: EmtmReading | None = None
        self.last_valid: EmtmReading | None = None
        self.last_valid_arrival_s = -math.inf
        self._last_frame: int | None = None

    def push(self, p: EmtmPacket) -> str | None:
        """Consumes one packet; returns the rejection reason, or None if it was accepted."""
        if p.frame_id >= 0 and p.frame_id == self._last_frame:
            self.rejections["repeated frame"] += 1
            return "repeated frame"
        self._last_frame = p.frame_id
        reading, why = self.converter.convert(p)
        if why is None:
            why = self._gate(reading)
        if why is not None:
            self.rejections[why] += 1
            reading = EmtmReading(0.0, 0.0, 0.0, LOST, 0.0, reading.t_sample_s)
        self.latest = reading
        if reading.valid:
            self.last_valid = reading
            self.last_valid_arrival_s = p.arrival_s
        return why

    def _gate(self, r: EmtmReading) -> str | None:
        prev = self.last_valid
        if prev is None:
            return None
        dt = r.t_sample_s - prev.t_sample_s
        if dt <= 0.0:
            return "out of order"
        if dt > self.cfg.rebaseline_after_s:
            return None  # a new baseline after a long gap
        allowed = self.cfg.max_relative_speed_mps * dt + self.cfg.jump_margin_m
        if math.hypot(r.x_m - prev.x_m, r.y_m - prev.y_m) <= allowed:
            return None
        if math.hypot(r.x_m + prev.x_m, r.y_m + prev.y_m) <= allowed:
            return "hemisphere flip"
        return "pose jump"


# ----------------------------------------------------------------------------- AmfiTrack


def packet_from_amfiprot(
    payload: Any, arrival_s: float, cfg: DeployEmtmConfig
) -> EmtmPacket | None:
    """An ``amfiprot_amfitrack`` EMF payload -> EmtmPacket (None for other payload types).

    Reads ``payload.emf.pos_x/y/z`` (device units, see ``position_unit_m``) and
    ``quat_x/y/z/w``; ``sensor_state`` (non-zero: tracking), ``metal_distortion`` (0..255)
    and ``frame_id`` when the payload has them (``EmfImuFrameIdPayload``). The meaning of
    ``sensor_state`` and the scale of ``metal_distortion`` are our reading of the library's
    fields: check them against your device's manual, the fixture tests pin this decoding.
    """
    emf = getattr(payload, "emf", None)
    if emf is None:
        return None
    state = getattr(payload, "sensor_state", None)
    md = getattr(payload, "metal_distortion", None)
    u = cfg.position_unit_m
    return EmtmPacket(
        position_m=(float(emf.pos_x) * u, float(emf.pos_y) * u, float(emf.pos_z) * u),
        quaternion_xyzw=(
            float(emf.quat_x),
            float(emf.quat_y),
            float(emf.quat_z),
            float(emf.quat_w),
        ),
        tracking=True if state is None else int(state) != 0,
        quality=math.nan,
        metal_distortion=math.nan if md is None else float(md) / 255.0,
        frame_id=int(getattr(payload, "frame_id", -1)),
        arrival_s=arrival_s,
        latency_s=cfg.latency_s,
    )


class AmfitrackSource:
    """Polls an AmfiTrack over USB; :meth:`poll` returns the packets that arrived.

    Args:
        cfg: the conversion settings (``usb_serial`` picks the device).
        clock: the run loop's steady clock (seconds).
        device: an already opened ``amfiprot`` device (tests, or a custom connection).
    """

    def __init__(
        self, cfg: DeployEmtmConfig, clock: Callable[[], float], device: Any = None
    ) -> None:
        self.cfg = cfg
        self.clock = clock
        self._conn = None
        if device is None:
            device = self._open()
        self.device = device

    def _open(self) -> Any:
        try:
            import amfiprot
            import amfiprot_amfitrack
        except ImportError as exc:
            raise ImportError(
                "the AmfiTrack source needs Amfitech's libraries: "
                'pip install "accompany-gym[amfitrack]" (amfiprot, amfiprot-amfitrack)'
            ) from exc
        serial = self.cfg.usb_serial or None
        conn = amfiprot.USBConnection(AMFITRACK_VENDOR_ID, AMFITRACK_PRODUCT_ID, serial)
        nodes = conn.find_nodes()
        if not nodes:
            raise RuntimeError(
                "no AmfiTrack node found on the USB connection: check the cable, the receiver's "
                "power and its pairing with the hub"
            )
        dev = amfiprot_amfitrack.Device(nodes[0])
        conn.start()
        self._conn = conn
        return dev

    def poll(self) -> list[EmtmPacket]:
        out = []
        while self.device.packet_available():
            packet = self.device.get_packet()
            if packet is None:
                break
            p = packet_from_amfiprot(packet.payload, self.clock(), self.cfg)
            if p is not None:
                out.append(p)
        return out

    def close(self) -> None:
        if self._conn is not None:
            self._conn.stop()
            self._conn = None
