"""The ROS 2 wire, as rmw_zenoh speaks it: CDR messages, key expressions, attachments, liveliness.

Pinned to **ROS 2 Jazzy Jalisco** with **rmw_zenoh_cpp 0.2.4 or later** (the Jazzy releases whose
attachment is the positional 33-byte form of ros2/rmw_zenoh#605, the Jazzy backport of #601;
Jazzy 0.2.3 and older wrote string-keyed attachments and are not supported). The same formats hold
for Kilted and Rolling of 2025-2026, which this module does not claim. Everything the bridge puts
on or takes from the ROS side is built or parsed here, nowhere else.

Data key expression (one per topic)::

    <domain>/<fully qualified topic, one leading and trailing '/' stripped>/<DDS type>/<type hash>
    0/robot1/cmd_vel/geometry_msgs::msg::dds_::Twist_/RIHS01_9c45bf16...

Attachment of every put (rmw_zenoh drops a sample without one, ros2/rmw_zenoh#479), 33 bytes::

    offset 0   i64 LE   sequence number (per publisher, from 1)
    offset 8   i64 LE   source timestamp, ns since the Unix epoch
    offset 16  u8       16 (LEB128 length of the gid)
    offset 17  16 bytes publisher gid

Liveliness tokens (graph discovery; ``/`` inside a name is written ``%``, an empty namespace or
enclave is ``%``)::

    @ros2_lv/<domain>/<zid>/<nid>/<nid>/NN/<enclave>/<namespace>/<node>
    @ros2_lv/<domain>/<zid>/<nid>/<eid>/MP|MS/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>

QoS chunk ``<reliability>:<durability>:<history>,<depth>:<deadline s>,<ns>:<lifespan s>,<ns>:
<liveliness>,<lease s>,<ns>``, a component empty where it is rmw_zenoh's default (reliable,
volatile, keep-last, infinite durations, automatic liveliness).

Payloads are CDR (XCDR1) with the 4-byte encapsulation header ``00 01 00 00`` (little endian);
alignment counts from the end of that header. Sizes: Twist 52 bytes, PoseStamped 84 bytes with
``frame_id = "world"``. Decoders return validated values or raise :class:`formation.wire.Reject`.
"""
from __future__ import annotations

import hashlib
import math
import struct
from dataclasses import dataclass

from .wire import Reject

DISTRO = "jazzy"
DISTROS = ("jazzy",)
RMW_RELEASE = "rmw_zenoh_cpp >= 0.2.4 (ROS 2 Jazzy)"
ADMIN_SPACE = "@ros2_lv"
ENCODING = "application/cdr"

MAX_POSE_PAYLOAD = 4096       # bytes: a PoseStamped or Odometry is ~100-700 bytes
MAX_FRAME_ID = 255            # characters of a header frame_id we accept
ATTACHMENT_SIZE = 33
GID_SIZE = 16

_CDR_LE = b"\x00\x01\x00\x00"
_CDR_BE = b"\x00\x00\x00\x00"


@dataclass(frozen=True)
class RosType:
    """A ROS 2 message type as rmw_zenoh names it on the wire."""
    name: str          # geometry_msgs/msg/Twist
    dds: str           # geometry_msgs::msg::dds_::Twist_
    hash: str          # RIHS01_<sha256 hex> of the Jazzy definition


# RIHS01 hashes of the Jazzy definitions (tests recompute them with rosbags' Jazzy type store).
TWIST = RosType("geometry_msgs/msg/Twist", "geometry_msgs::msg::dds_::Twist_",
                "RIHS01_9c45bf16fe0983d80e3cfe750d6835843d265a9a6c46bd2e609fcddde6fb8d2a")
POSE_STAMPED = RosType("geometry_msgs/msg/PoseStamped", "geometry_msgs::msg::dds_::PoseStamped_",
                       "RIHS01_10f3786d7d40fd2b54367835614bff85d4ad3b5dab62bf8bca0cc232d73b4cd8")
ODOMETRY = RosType("nav_msgs/msg/Odometry", "nav_msgs::msg::dds_::Odometry_",
                   "RIHS01_3cc97dc7fb7502f8714462c526d369e35b603cfc34d946e3f2eda2766dfec6e0")
POSE_TYPES = {"pose": POSE_STAMPED, "odom": ODOMETRY}

#: keep-last 10, reliable, volatile: what ``create_publisher(..., 10)`` declares.
QOS_DEFAULT_10 = "::,10:,:,:,,"


# ---------------------------------------------------------------- names and keys
def mangle(name: str) -> str:
    """A ROS name as one liveliness chunk: every ``/`` becomes ``%``; empty or ``/`` is ``%``."""
    return "%" if name in ("", "/") else name.replace("/", "%")


def topic_name(template: str, robot: int) -> str:
    """The fully qualified topic of a robot from a template such as ``/robot{i}/cmd_vel``."""
    name = template.format(i=robot)
    return name if name.startswith("/") else "/" + name


def check_topic_template(template: str) -> str:
    """Validate a topic template (one line ValueError): ROS name characters and ``{i}``."""
    try:
        a, b = topic_name(template, 1), topic_name(template, 2)
    except (KeyError, IndexError, ValueError) as exc:
        raise ValueError(f"topic template {template!r}: only {{i}} (the robot id) may be substituted ({exc})")
    if a == b:
        raise ValueError(f"topic template {template!r} must contain {{i}} (one topic per robot)")
    body = a[1:].split("/")
    if any(not part or not all(c.isalnum() or c == "_" for c in part) or part[0].isdigit() for part in body):
        raise ValueError(f"topic template {template!r}: {a!r} is not a valid ROS 2 topic name")
    return template


def topic_key(domain: int, topic: str, rtype: RosType) -> str:
    """The data key expression of a topic (one leading and one trailing ``/`` stripped)."""
    name = topic[1:] if topic.startswith("/") else topic
    name = name[:-1] if name.endswith("/") else name
    return f"{domain}/{name}/{rtype.dds}/{rtype.hash}"


def node_token(domain: int, zid: str, nid: int, namespace: str, node: str, enclave: str = "") -> str:
    """Liveliness token of a node (its entity id is its node id)."""
    return f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{nid}/NN/{mangle(enclave)}/{mangle(namespace)}/{mangle(node)}"


def endpoint_token(domain: int, zid: str, nid: int, eid: int, kind: str, namespace: str, node: str,
                   topic: str, rtype: RosType, qos: str = QOS_DEFAULT_10, enclave: str = "") -> str:
    """Liveliness token of a publisher (``MP``) or subscription (``MS``) of a node."""
    if kind not in ("MP", "MS"):
        raise ValueError(f"endpoint kind {kind!r}: expected MP or MS")
    return (f"{ADMIN_SPACE}/{domain}/{zid}/{nid}/{eid}/{kind}/{mangle(enclave)}/{mangle(namespace)}/"
            f"{mangle(node)}/{mangle(topic)}/{rtype.dds}/{rtype.hash}/{qos}")


def gid_of(token: str) -> bytes:
    """A 16-byte publisher gid derived from its liveliness token (unique per endpoint).

    rmw_zenoh_cpp uses XXH3-128 of the token; any 16 unique bytes are accepted by receivers,
    which only compare gids. BLAKE2b-128 avoids another dependency.
    """
    return hashlib.blake2b(token.encode(), digest_size=GID_SIZE).digest()


# ---------------------------------------------------------------- attachment
_ATT = struct.Struct("<qqB16s")


def attachment(seq: int, timestamp_ns: int, gid: bytes) -> bytes:
    """The 33-byte rmw_zenoh (Jazzy >= 0.2.4) attachment of one published sample."""
    if len(gid) != GID_SIZE:
        raise ValueError(f"gid must be {GID_SIZE} bytes, got {len(gid)}")
    return _ATT.pack(seq, timestamp_ns, GID_SIZE, gid)


def parse_attachment(data: bytes) -> tuple[int, int, bytes]:
    """-> ``(sequence number, source timestamp ns, gid)``; Reject when not the 33-byte form."""
    if data is None or len(data) != ATTACHMENT_SIZE:
        raise Reject("bad attachment")
    seq, ts, n, gid = _ATT.unpack(data)
    if n != GID_SIZE:
        raise Reject("bad attachment")
    return seq, ts, gid


# ---------------------------------------------------------------- CDR encoders
_TWIST = struct.Struct("<4s6d")


def encode_twist(v: float, omega: float) -> bytes:
    """A ``geometry_msgs/msg/Twist`` with linear.x = v (m/s), angular.z = omega (rad/s); 52 bytes."""
    return _TWIST.pack(_CDR_LE, float(v), 0.0, 0.0, 0.0, 0.0, float(omega))


ZERO_TWIST = encode_twist(0.0, 0.0)


def _string(s: str, offset: int) -> tuple[bytes, int]:
    """CDR string at payload offset ``offset`` (4-aligned): u32 length with the NUL, bytes, NUL."""
    raw = s.encode() + b"\x00"
    pad = (-offset) % 4
    out = b"\x00" * pad + struct.pack("<I", len(raw)) + raw
    return out, offset + len(out)


def _align(offset: int, n: int) -> bytes:
    return b"\x00" * ((-offset) % n)


def _header(stamp_s: float, frame_id: str) -> tuple[bytes, int]:
    sec = math.floor(stamp_s)
    nsec = min(int(round((stamp_s - sec) * 1e9)), 999_999_999)
    head = struct.pack("<iI", sec, nsec)
    s, off = _string(frame_id, len(head))
    return head + s, off


def quaternion_z(theta: float) -> tuple[float, float, float, float]:
    """(x, y, z, w) of a rotation by ``theta`` rad about z."""
    return 0.0, 0.0, math.sin(0.5 * theta), math.cos(0.5 * theta)


def encode_pose_stamped(stamp_s: float, x: float, y: float, theta: float, frame_id: str = "world") -> bytes:
    """A ``geometry_msgs/msg/PoseStamped`` of a planar pose (m, m, rad) stamped ``stamp_s`` (s)."""
    head, off = _header(stamp_s, frame_id)
    pad = _align(off, 8)
    return _CDR_LE + head + pad + struct.pack("<7d", x, y, 0.0, *quaternion_z(theta))


def encode_odometry(stamp_s: float, x: float, y: float, theta: float, v: float = 0.0, omega: float = 0.0,
                    frame_id: str = "odom", child_frame_id: str = "base_link") -> bytes:
    """A ``nav_msgs/msg/Odometry`` (zero covariances) of a planar pose and body twist."""
    head, off = _header(stamp_s, frame_id)
    child, off = _string(child_frame_id, off)
    pad = _align(off, 8)
    zeros = struct.pack("<36d", *([0.0] * 36))
    return (_CDR_LE + head + child + pad + struct.pack("<7d", x, y, 0.0, *quaternion_z(theta)) + zeros
            + struct.pack("<6d", v, 0.0, 0.0, 0.0, 0.0, omega) + zeros)


# ---------------------------------------------------------------- CDR decoders
class _Reader:
    """Bounds-checked CDR reader; alignment from the end of the encapsulation header."""

    def __init__(self, payload: bytes):
        if len(payload) > MAX_POSE_PAYLOAD:
            raise Reject("oversized")
        if len(payload) < 4:
            raise Reject("malformed")
        enc = bytes(payload[:4])
        if enc == _CDR_LE:
            self.e = "<"
        elif enc == _CDR_BE:
            self.e = ">"
        else:
            raise Reject("not CDR")
        self.b = payload
        self.o = 0

    def _take(self, fmt: str, size: int, align: int):
        self.o += (-self.o) % align
        start = 4 + self.o
        if start + size > len(self.b):
            raise Reject("malformed")
        self.o += size
        return struct.unpack_from(self.e + fmt, self.b, start)

    def doubles(self, n: int):
        vals = self._take(f"{n}d", 8 * n, 8)
        if not all(math.isfinite(v) for v in vals):
            raise Reject("non-finite pose")
        return vals

    def stamp(self) -> float:
        sec, nsec = self._take("iI", 8, 4)
        if nsec >= 1_000_000_000:
            raise Reject("bad stamp")
        return sec + nsec * 1e-9

    def string(self) -> str:
        (n,) = self._take("I", 4, 4)
        if n < 1 or n > MAX_FRAME_ID + 1:
            raise Reject("bad string")
        start = 4 + self.o
        raw = bytes(self.b[start:start + n])
        if len(raw) != n or raw[-1] != 0:
            raise Reject("bad string")
        self.o += n
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise Reject("bad string") from None

    def end(self):
        if 4 + self.o + 8 <= len(self.b):        # only padding may follow (up to 7 bytes)
            raise Reject("trailing bytes")


def yaw_of(qx: float, qy: float, qz: float, qw: float) -> float:
    """Heading (rad, (-pi, pi]) of a quaternion; Reject when it is (near) zero."""
    n = qx * qx + qy * qy + qz * qz + qw * qw
    if not n > 1e-12:
        raise Reject("zero quaternion")
    return math.atan2(2.0 * (qw * qz + qx * qy), n - 2.0 * (qy * qy + qz * qz))


def _pose(r: _Reader):
    x, y, _z, qx, qy, qz, qw = r.doubles(7)
    return x, y, yaw_of(qx, qy, qz, qw)


def decode_pose_stamped(payload: bytes) -> tuple[float, float, float, float]:
    """-> ``(stamp s, x m, y m, heading rad)`` of a PoseStamped; Reject when malformed."""
    r = _Reader(payload)
    t = r.stamp()
    r.string()
    x, y, th = _pose(r)
    r.end()
    return t, x, y, th


def decode_odometry(payload: bytes) -> tuple[float, float, float, float]:
    """-> ``(stamp s, x m, y m, heading rad)`` of an Odometry's pose; Reject when malformed."""
    r = _Reader(payload)
    t = r.stamp()
    r.string()
    r.string()
    x, y, th = _pose(r)
    r.doubles(36)
    r.doubles(6)
    r.doubles(36)
    r.end()
    return t, x, y, th


def decode_twist(payload: bytes) -> tuple[float, float]:
    """-> ``(linear.x, angular.z)`` of a Twist (the stand-in side uses its own library)."""
    if len(payload) != _TWIST.size:
        raise Reject("malformed")
    enc, lx, _ly, _lz, _ax, _ay, az = _TWIST.unpack(payload)
    if enc != _CDR_LE or not (math.isfinite(lx) and math.isfinite(az)):
        raise Reject("malformed")
    return lx, az


POSE_DECODERS = {"pose": decode_pose_stamped, "odom": decode_odometry}
