"""ROS bags without ROS (``rosbags``): record a simulated episode, read a session back.

Topics (configurable, :class:`TopicConfig`), all standard message types:

=====================  ================================  ========================================
topic                  type                              content
=====================  ================================  ========================================
``/scan``              ``sensor_msgs/msg/LaserScan``     the LiDAR scan (REP 117), stamp = sample
``/emtm/pose``         ``geometry_msgs/msg/PoseStamped`` the receiver in the transmitter frame
``/emtm/status``       ``diagnostic_msgs/msg/            per sample: ``status`` (tracking,
                       DiagnosticArray``                 uncertain, lost) and ``quality``; same
                                                         stamp as its pose (lost: no pose)
``/odom``              ``nav_msgs/msg/Odometry``         the measured twist
``/cmd_vel``           ``geometry_msgs/msg/Twist``       the command sent at each control tick
=====================  ================================  ========================================

A message's bag time is when it arrived (for a simulated episode: the control tick at which
the reading became visible); its header stamp is when it was sampled. Reading a bag turns
each message into the deployment pipeline's readings with ``arrival_s`` = bag time and
``latency_s`` = bag time - stamp, so the pipeline sees the session as the robot saw it. The
control ticks are the ``cmd_vel`` times (or a grid at the control rate if there are none).
``rosbags`` reads ROS 1 bags too (``.bag`` files); their types come from the bag itself.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from accompany_gym.config_base import ConfigBase
from accompany_gym.deploy.messages import (
    emtm_from_ros_pose,
    emtm_status_from_ros,
    lost_emtm_packet,
    quaternion_from_yaw,
    scan_from_ros,
    stamp_seconds,
    twist_from_ros,
)
from accompany_gym.deploy.pipeline import Reading

#: Simulated bags start here, so samples taken before t = 0 (at reset) keep positive stamps.
SIM_BASE_NS = 1_000_000_000
CUSTOM_PREFIX = "accompany_gym."


def _rosbags() -> Any:
    try:
        import rosbags
    except ImportError as exc:
        raise ImportError(
            'bag recording and replay need rosbags: pip install "accompany-gym[deploy]"'
        ) from exc
    return rosbags


@dataclass(frozen=True)
class TopicConfig(ConfigBase):
    scan: str = "/scan"
    emtm_pose: str = "/emtm/pose"
    emtm_status: str = "/emtm/status"
    odom: str = "/odom"
    cmd_vel: str = "/cmd_vel"
    #: Frame names written into headers.
    scan_frame: str = "laser"
    emtm_frame: str = "emtm_transmitter"
    odom_frame: str = "odom"
    base_frame: str = "base_link"


def _ns(t_s: float) -> int:
    return SIM_BASE_NS + round(t_s * 1e9)


class BagWriter:
    """Writes the topics above into a ROS 2 bag (a directory: sqlite3, ROS 2 Humble message
    definitions) or, with ``ros1=True``, a ROS 1 ``.bag`` file (Noetic definitions)."""

    def __init__(
        self,
        path: str | Path,
        topics: TopicConfig | None = None,
        custom: dict[str, str] | None = None,
        ros1: bool = False,
    ) -> None:
        _rosbags()
        from rosbags.typesys import Stores, get_typestore

        self.topics = topics or TopicConfig()
        self.ros1 = ros1
        self.ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        self.path = Path(path)
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists; give a new bag path or delete it")
        if ros1:
            from rosbags.rosbag1 import Writer as Writer1

            self._w: Any = Writer1(self.path)
            self._w.open()
        else:
            from rosbags.rosbag2 import Writer as Writer2

            self._w = Writer2(self.path, version=8)
            self._w.open()
            for k, v in (custom or {}).items():
                self._w.set_custom_data(CUSTOM_PREFIX + k, v)
        self._seq = 0
        t = self.topics
        types = {
            t.scan: "sensor_msgs/msg/LaserScan",
            t.emtm_pose: "geometry_msgs/msg/PoseStamped",
            t.emtm_status: "diagnostic_msgs/msg/DiagnosticArray",
            t.odom: "nav_msgs/msg/Odometry",
            t.cmd_vel: "geometry_msgs/msg/Twist",
        }
        self._conn = {
            topic: self._w.add_connection(topic, mt, typestore=self.ts)
            for topic, mt in types.items()
        }
        self._types = types
        T = self.ts.types
        self._Time = T["builtin_interfaces/msg/Time"]
        self._Header = T["std_msgs/msg/Header"]

    def _header(self, t_s: float, frame: str) -> Any:
        ns = _ns(t_s)
        stamp = self._Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)
        if self.ros1:
            self._seq += 1
            return self._Header(seq=self._seq, stamp=stamp, frame_id=frame)
        return self._Header(stamp=stamp, frame_id=frame)

    def _write(self, topic: str, t_s: float, msg: Any) -> None:
        mt = self._types[topic]
        data = self.ts.serialize_ros1(msg, mt) if self.ros1 else self.ts.serialize_cdr(msg, mt)
        self._w.write(self._conn[topic], _ns(t_s), data)

    def scan(
        self,
        arrival_s: float,
        sample_s: float,
        ranges: np.ndarray,
        angle_min: float,
        increment: float,
        range_min: float,
        range_max: float,
        scan_time_s: float,
    ) -> None:
        T = self.ts.types
        r = np.asarray(ranges, dtype=np.float32)
        msg = T["sensor_msgs/msg/LaserScan"](
            header=self._header(sample_s, self.topics.scan_frame),
            angle_min=float(angle_min),
            angle_max=float(angle_min + increment * (len(r) - 1)),
            angle_increment=float(increment),
            time_increment=0.0,
            scan_time=float(scan_time_s),
            range_min=float(range_min),
            range_max=float(range_max),
            ranges=r,
            intensities=np.zeros(0, np.float32),
        )
        self._write(self.topics.scan, arrival_s, msg)

    def emtm(
        self,
        arrival_s: float,
        sample_s: float,
        pose: tuple[float, float, float] | None,
        status: str,
        quality: float,
    ) -> None:
        """One tracker sample; ``pose`` (receiver in the transmitter frame, x y yaw) is None
        when lost."""
        T = self.ts.types
        KV = T["diagnostic_msgs/msg/KeyValue"]
        st = T["diagnostic_msgs/msg/DiagnosticStatus"](
            level={"tracking": 0, "uncertain": 1}.get(status, 2),
            name="emtm",
            message=status,
            hardware_id="amfitrack",
            values=[KV(key="status", value=status), KV(key="quality", value=repr(float(quality)))],
        )
        header = self._header(sample_s, self.topics.emtm_frame)
        self._write(
            self.topics.emtm_status,
            arrival_s,
            T["diagnostic_msgs/msg/DiagnosticArray"](header=header, status=[st]),
        )
        if pose is not None:
            qx, qy, qz, qw = quaternion_from_yaw(pose[2])
            msg = T["geometry_msgs/msg/PoseStamped"](
                header=header,
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](
                        x=float(pose[0]), y=float(pose[1]), z=0.0
                    ),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=qx, y=qy, z=qz, w=qw),
                ),
            )
            self._write(self.topics.emtm_pose, arrival_s, msg)

    def _twist(self, v: float, w: float) -> Any:
        T = self.ts.types
        V3 = T["geometry_msgs/msg/Vector3"]
        return T["geometry_msgs/msg/Twist"](
            linear=V3(x=float(v), y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=float(w))
        )

    def odom(self, arrival_s: float, v: float, w: float) -> None:
        T = self.ts.types
        cov = np.zeros(36, np.float64)
        msg = T["nav_msgs/msg/Odometry"](
            header=self._header(arrival_s, self.topics.odom_frame),
            child_frame_id=self.topics.base_frame,
            pose=T["geometry_msgs/msg/PoseWithCovariance"](
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=0.0, y=0.0, z=0.0),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                ),
                covariance=cov,
            ),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=self._twist(v, w), covariance=cov.copy()
            ),
        )
        self._write(self.topics.odom, arrival_s, msg)

    def cmd_vel(self, t_s: float, v: float, w: float) -> None:
        self._write(self.topics.cmd_vel, t_s, self._twist(v, w))

    def close(self) -> None:
        self._w.close()

    def __enter__(self) -> BagWriter:
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


@dataclass
class BagSession:
    """A recorded session as the pipeline consumes it (times in s from the bag's start)."""

    readings: list[tuple[float, Reading]]
    ticks: list[float]
    commands: list[tuple[float, float]]
    custom: dict[str, str] = field(default_factory=dict)
    start_ns: int = 0
    #: What was lost reading a damaged bag (None: read whole).
    damage: str | None = None

    def sources(self) -> list[ReplaySource]:
        return [ReplaySource(self.readings)]


class ReplaySource:
    """Hands out recorded readings whose arrival time has come (``poll(now)``)."""

    def __init__(self, readings: Iterable[tuple[float, Reading]]) -> None:
        self._items = sorted(readings, key=lambda x: x[0])
        self._i = 0

    def poll(self, now_s: float) -> list[Reading]:
        out = []
        items = self._items
        while self._i < len(items) and items[self._i][0] <= now_s + 1e-9:
            out.append(items[self._i][1])
            self._i += 1
        return out


#: A session longer than this, or with a silence longer than MAX_GAP_S, is cut there: a single
#: late message must not turn a minute's recording into days of replay ticks.
MAX_SESSION_S = 6 * 3600.0
MAX_GAP_S = 60.0

_Raw = tuple[str, str, int, Any]  # topic, message type, log time [ns], deserialised message


def read_bag(
    path: str | Path, topics: TopicConfig | None = None, rate_hz: float = 30.0
) -> BagSession:
    """Reads a ROS 1 or ROS 2 bag into a :class:`BagSession`, message by message.

    A damaged bag (cut by a power loss, a truncated copy) keeps what it holds: when rosbags
    cannot open or finish it, the file is read again record by record (ROS 2: the sqlite
    rows; ROS 1: the chunks) up to the damage, and :attr:`BagSession.damage` says what was
    lost. A silence longer than :data:`MAX_GAP_S` or a session longer than
    :data:`MAX_SESSION_S` ends the session there (also noted).

    Raises FileNotFoundError for a missing bag and ValueError for a file that is no bag, a
    bag with nothing readable, or one with neither a scan nor an EMTM topic of the configured
    names (the message lists the bag's topics).
    """
    _rosbags()
    p = Path(path)
    if not p.exists():
        raise FileNotFoundError(f"no bag at {str(p)!r}")
    t = topics or TopicConfig()
    wanted = {t.scan, t.emtm_pose, t.emtm_status, t.odom, t.cmd_vel}
    raw: list[_Raw] = []
    names: set[str] = set()
    damage = None
    try:
        damage = _read_with_rosbags(p, wanted, raw, names)
    except Exception as first:  # rosbags cannot open it: read what the records hold
        raw.clear()
        names.clear()
        try:
            damage = _recover(p, wanted, raw, names)
        except Exception as exc:
            raise ValueError(
                f"cannot read {str(p)!r} as a ROS 1 .bag file or a ROS 2 bag folder "
                f"({type(first).__name__}: {first})"
            ) from exc
        if not raw and not names:
            raise ValueError(
                f"cannot read {str(p)!r} as a ROS 1 .bag file or a ROS 2 bag folder "
                f"({type(first).__name__}: {first})"
            ) from first
        damage = damage or f"rosbags could not open it ({type(first).__name__}: {first})"
    if t.scan not in names and t.emtm_pose not in names:
        raise ValueError(
            f"{p} has neither {t.scan!r} nor {t.emtm_pose!r}; its topics: {', '.join(sorted(names))}. "
            "Set the topic names (deploy config 'topics')"
        )
    raw.sort(key=lambda m: m[2])
    start = raw[0][2] if raw else 0
    cut = _cut_at_gap(raw, start)
    if cut is not None:
        raw, note = cut
        damage = f"{damage}; {note}" if damage else note
    readings: list[tuple[float, Reading]] = []
    ticks: list[float] = []
    commands: list[tuple[float, float]] = []
    pending: dict[int, tuple[str, float]] = {}
    for topic, _, ns, msg in raw:
        arrival = (ns - start) * 1e-9
        if topic == t.cmd_vel:
            ticks.append(arrival)
            commands.append((float(msg.linear.x), float(msg.angular.z)))
            continue
        if topic == t.odom:
            readings.append((arrival, twist_from_ros(msg, arrival)))
            continue
        stamp_ns = _stamp_ns(msg.header.stamp)
        latency = (ns - stamp_ns) * 1e-9
        if topic == t.scan:
            readings.append((arrival, scan_from_ros(msg, arrival, latency)))
        elif topic == t.emtm_status:
            parsed = emtm_status_from_ros(msg)
            if parsed is None:
                continue
            if parsed[0] == "lost":
                readings.append((arrival, lost_emtm_packet(arrival, latency)))
            else:
                pending[stamp_ns] = parsed
        else:  # emtm pose
            st: tuple[str | None, float] = pending.pop(stamp_ns, (None, math.nan))
            readings.append((arrival, emtm_from_ros_pose(msg, arrival, latency, *st)))
    try:
        custom = _custom_data(p)
    except Exception:  # a damaged metadata.yaml: the session without its notes
        custom = {}
    if not ticks:
        end = max((a for a, _ in readings), default=0.0)
        ticks = list(np.arange(0.0, end + 1e-9, 1.0 / rate_hz))
    return BagSession(readings, ticks, commands, custom, start, damage)


def _read_with_rosbags(p: Path, wanted: set[str], out: list[_Raw], names: set[str]) -> str | None:
    """rosbags' reader; a failure while iterating keeps the messages read so far."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    reader = AnyReader([p], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
    reader.open()
    try:
        names.update(c.topic for c in reader.connections)
        conns = [c for c in reader.connections if c.topic in wanted]
        try:
            for conn, ns, data in reader.messages(connections=conns):
                out.append((conn.topic, conn.msgtype, ns, reader.deserialize(data, conn.msgtype)))
        except Exception as exc:
            return f"read {len(out)} messages, then the bag is damaged ({type(exc).__name__}: {exc})"
    finally:
        reader.close()
    return None


def _recover(p: Path, wanted: set[str], out: list[_Raw], names: set[str]) -> str | None:
    if p.is_dir() or p.suffix == ".db3":
        dbs = sorted(p.glob("*.db3")) if p.is_dir() else [p]
        if not dbs:
            raise ValueError("no .db3 file in the folder")
        notes = [n for db in dbs if (n := _recover_sqlite(db, wanted, out, names))]
        return "; ".join(notes) or None
    return _recover_ros1(p, wanted, out, names)


def _recover_sqlite(db: Path, wanted: set[str], out: list[_Raw], names: set[str]) -> str | None:
    """The rows of a ROS 2 sqlite3 bag in storage order, up to the first unreadable page."""
    import sqlite3

    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    raw = db.read_bytes()
    if len(raw) < 100 or not raw.startswith(b"SQLite format 3\x00"):
        raise ValueError(f"{db.name} is not an sqlite3 file (or is cut before its header)")
    page = int.from_bytes(raw[16:18], "big")
    page = 65536 if page == 1 else page
    pages = int.from_bytes(raw[28:32], "big")
    source = db
    tmp = None
    if page and pages and len(raw) < page * pages:
        # A cut file: sqlite refuses it whole, but with the missing pages zero-filled it reads
        # every row stored before the cut and stops at the first missing page.
        import tempfile

        tmp = tempfile.NamedTemporaryFile(suffix=".db3", delete=False)
        tmp.write(raw + bytes(page * pages - len(raw)))
        tmp.close()
        source = Path(tmp.name)
    con = sqlite3.connect(f"file:{source}?mode=ro", uri=True)
    try:
        topics = {i: (n, ty) for i, n, ty in con.execute("SELECT id, name, type FROM topics")}
        names.update(n for n, _ in topics.values())
        n0 = len(out)
        try:
            for topic_id, ns, data in con.execute("SELECT topic_id, timestamp, data FROM messages"):
                name, ty = topics.get(topic_id, ("", ""))
                if name in wanted:
                    out.append((name, ty, int(ns), ts.deserialize_cdr(bytes(data), ty)))
        except Exception as exc:
            return (
                f"{db.name}: kept {len(out) - n0} messages before the damage "
                f"({type(exc).__name__}: {exc})"
            )
    finally:
        con.close()
        if tmp is not None:
            Path(tmp.name).unlink(missing_ok=True)
    if source is not db:
        return f"{db.name} is cut short: kept the {len(out) - n0} messages it holds"
    return None


def _recover_ros1(p: Path, wanted: set[str], out: list[_Raw], names: set[str]) -> str | None:
    """A ROS 1 bag read record by record from the start (its index, at the end, may be
    lost): connection and message records, inside uncompressed or bz2 chunks."""
    import bz2
    import struct

    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    blob = p.read_bytes()
    magic = b"#ROSBAG V2.0\n"
    if not blob.startswith(magic):
        raise ValueError("not a ROS 1 bag (no '#ROSBAG V2.0' header)")
    conns: dict[int, tuple[str, str]] = {}

    def fields(head: bytes) -> dict[str, bytes]:
        f, k = {}, 0
        while k + 4 <= len(head):
            (n,) = struct.unpack_from("<I", head, k)
            item = head[k + 4 : k + 4 + n]
            if len(item) < n or b"=" not in item:
                raise ValueError("a broken record header")
            key, _, value = item.partition(b"=")
            f[key.decode()] = value
            k += 4 + n
        return f

    def records(buf: bytes, pos: int, end: int, partial_chunks: bool = False):
        """Yields (fields, data, complete); stops at damage. With ``partial_chunks`` a cut
        uncompressed chunk is yielded with the bytes that are there (complete=False)."""
        while pos + 4 <= end:
            (hl,) = struct.unpack_from("<I", buf, pos)
            if pos + 4 + hl + 4 > end:
                raise EOFError(f"a record cut at byte {pos}")
            head = fields(buf[pos + 4 : pos + 4 + hl])
            (dl,) = struct.unpack_from("<I", buf, pos + 4 + hl)
            start = pos + 8 + hl
            if start + dl > end:
                if partial_chunks and head.get("op", b"")[:1] == b"\x05":
                    yield head, buf[start:end], False
                    return
                raise EOFError(f"a record cut at byte {pos}")
            yield head, buf[start : start + dl], True
            pos = start + dl

    def handle(head: dict[str, bytes], data: bytes) -> None:
        op = head.get("op", b"\x00")[:1]
        if op == b"\x07":  # connection
            cid = struct.unpack("<I", head["conn"])[0]
            info = fields(data)
            topic = head.get("topic", info.get("topic", b"")).decode()
            ty = info["type"].decode()
            conns[cid] = (topic, ty if "/msg/" in ty else ty.replace("/", "/msg/", 1))
            names.add(topic)
        elif op == b"\x02":  # message data
            cid = struct.unpack("<I", head["conn"])[0]
            sec, nsec = struct.unpack("<II", head["time"])
            topic, ty = conns.get(cid, ("", ""))
            if topic in wanted:
                out.append((topic, ty, sec * 10**9 + nsec, ts.deserialize_ros1(data, ty)))

    cut = None
    try:
        for head, data, complete in records(blob, len(magic), len(blob), partial_chunks=True):
            op = head.get("op", b"\x00")[:1]
            if op == b"\x05":  # chunk
                kind = head.get("compression", b"none")
                if kind == b"bz2":
                    data = bz2.decompress(data)  # a cut bz2 chunk raises: nothing of it kept
                elif kind != b"none":
                    raise ValueError(f"chunks compressed with {kind.decode()!r} cannot be recovered")
                if not complete:
                    cut = f"the last chunk is cut after {len(data)} of its bytes"
                for inner, payload, _ in records(data, 0, len(data)):
                    handle(inner, payload)
            else:
                handle(head, data)
    except Exception as exc:
        why = f"{cut}: " if cut else ""
        return f"kept {len(out)} messages before the damage ({why}{type(exc).__name__}: {exc})"
    return f"kept {len(out)} messages ({cut})" if cut else None


def _cut_at_gap(raw: list[_Raw], start: int) -> tuple[list[_Raw], str] | None:
    if not raw:
        return None
    times = np.array([m[2] for m in raw], dtype=np.int64)
    gaps = np.diff(times) * 1e-9
    long_gap = np.flatnonzero(gaps > MAX_GAP_S)
    end = len(raw)
    note = None
    if len(long_gap):
        end = int(long_gap[0]) + 1
        note = (
            f"a silence of {gaps[long_gap[0]]:.0f} s after {(times[end - 1] - start) * 1e-9:.1f} s: "
            f"the session ends there ({len(raw) - end} later messages dropped)"
        )
    over = np.flatnonzero((times[:end] - start) * 1e-9 > MAX_SESSION_S)
    if len(over):
        end = int(over[0])
        note = f"the session is cut at {MAX_SESSION_S:.0f} s ({len(raw) - end} messages dropped)"
    return (raw[:end], note) if note else None


def _stamp_ns(stamp: Any) -> int:
    if hasattr(stamp, "nanosec"):
        return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)
    return round(stamp_seconds(stamp) * 1e9)


def _custom_data(p: Path) -> dict[str, str]:
    meta = p / "metadata.yaml" if p.is_dir() else None
    if meta is None or not meta.exists():
        return {}
    from ruamel.yaml import YAML  # a dependency of rosbags

    data = YAML(typ="safe").load(meta.read_text())
    custom = (data or {}).get("rosbag2_bagfile_information", {}).get("custom_data") or {}
    return {
        k[len(CUSTOM_PREFIX) :]: str(v) for k, v in custom.items() if k.startswith(CUSTOM_PREFIX)
    }


def env_config_json(cfg: Any) -> str:
    return json.dumps(cfg.to_dict(), separators=(",", ":"))
