"""A ROS 2 robot stand-in, one robot per process, written on zenoh-ros2-sdk and rosbags.

It does not import ``formation``: it is the other side of the wire, built on an independent
rmw_zenoh implementation (``zenoh-ros2-sdk``, whose CDR is ``rosbags``), so the tests check the
bridge against someone else's reading of the formats. The message types are registered here by
hand (their Jazzy definitions), since the SDK's registry would fetch them from the internet.

The robot (namespace ``/robot<i>``, node ``robot<i>_driver``):
- subscribes to ``/robot<i>/cmd_vel`` (``geometry_msgs/msg/Twist``); like rmw_zenoh it drops a
  sample whose attachment is not the 33-byte Jazzy form (and counts it);
- integrates the unicycle exactly (arcs) with the e-puck wheel limits, the command held from its
  arrival (zero-order hold);
- publishes ``/robot<i>/pose`` (``geometry_msgs/msg/PoseStamped``, frame ``world``, stamped with
  the wall clock) at ``--rate`` Hz; with ``--odom`` ``/robot<i>/odom`` (``nav_msgs/msg/Odometry``).

``--session-config FILE`` opens the session from a Zenoh session config file, as a real rmw_zenoh
node does with ``ZENOH_SESSION_CONFIG_URI`` (e.g. the mutual-TLS client config of
``formation ros2-session``): the SDK reads the same variable, but replaces the file's
``connect/endpoints`` by ``tcp/<--router>``, so they are put back with ``ZENOH_CONFIG_OVERRIDE``
(which rmw_zenoh applies after the file too).

Every Twist received is appended to ``--log`` as a JSON line ``{"t", "v", "w", "seq"}`` (wall
clock s); at exit a last line ``{"summary": ...}``. ``--stop-poses-after S`` stops the poses S s
after the first non-zero Twist (a localization failure), the robot still obeying commands.

    python tests/ros2_robot.py --router 127.0.0.1:7447 --domain 0 --robot 1 --pose 0 0 0 --log r1.jsonl
"""
from __future__ import annotations

import argparse
import json
import math
import os
import signal
import struct
import sys
import threading
import time

# Jazzy definitions of the types used, dependencies first (the SDK's store starts empty).
MSG_DEFS = [
    ("builtin_interfaces/msg/Time", "int32 sec\nuint32 nanosec\n"),
    ("std_msgs/msg/Header", "builtin_interfaces/Time stamp\nstring frame_id\n"),
    ("geometry_msgs/msg/Point", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/msg/Quaternion", "float64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n"),
    ("geometry_msgs/msg/Pose", "Point position\nQuaternion orientation\n"),
    ("geometry_msgs/msg/PoseStamped", "std_msgs/Header header\nPose pose\n"),
    ("geometry_msgs/msg/Vector3", "float64 x\nfloat64 y\nfloat64 z\n"),
    ("geometry_msgs/msg/Twist", "Vector3 linear\nVector3 angular\n"),
    ("geometry_msgs/msg/PoseWithCovariance", "Pose pose\nfloat64[36] covariance\n"),
    ("geometry_msgs/msg/TwistWithCovariance", "Twist twist\nfloat64[36] covariance\n"),
    ("nav_msgs/msg/Odometry", "std_msgs/Header header\nstring child_frame_id\n"
                              "geometry_msgs/PoseWithCovariance pose\ngeometry_msgs/TwistWithCovariance twist\n"),
]
DEFS = dict(MSG_DEFS)
WHEEL_MAX = 0.129     # m/s, e-puck
AXLE = 0.053          # m, e-puck


def limited(v, w, wheel_max=WHEEL_MAX, axle=AXLE):
    """e-puck wheel limits: clamp each wheel, then back to (v, w)."""
    right = max(-wheel_max, min(wheel_max, v + 0.5 * axle * w))
    left = max(-wheel_max, min(wheel_max, v - 0.5 * axle * w))
    return 0.5 * (right + left), (right - left) / axle


def arc(x, y, th, v, w, dt):
    """Exact unicycle motion over dt with (v, w) held."""
    if abs(w) < 1e-9:
        return x + v * dt * math.cos(th), y + v * dt * math.sin(th), th
    th2 = th + w * dt
    return x + v / w * (math.sin(th2) - math.sin(th)), y - v / w * (math.cos(th2) - math.cos(th)), th2


def attachment_ok(att) -> bool:
    """The Jazzy (rmw_zenoh_cpp >= 0.2.4) attachment: i64 seq, i64 ns, LEB128 16, 16-byte gid."""
    if att is None:
        return False
    b = att.to_bytes()
    return len(b) == 33 and b[16] == 16


class Robot:
    def __init__(self, args):
        from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, ZenohSession

        host, port = args.router.rsplit(":", 1)
        self.session = ZenohSession.get_instance(host, int(port))
        for name, text in MSG_DEFS:
            self.session.register_message_type(text, name)
        store = self.session.store
        self.types = store.types
        self.lock = threading.Lock()
        self.x, self.y, self.th = args.pose
        self.v = self.w = 0.0
        self.t = time.time()
        self.rate = args.rate
        self.stop_after = args.stop_poses_after
        self.t_first_move = None
        self.log = open(args.log, "a", buffering=1) if args.log else None
        self.received = self.bad_attachment = self.published = 0
        self.t_last_pose = None
        i, ns = args.robot, f"/robot{args.robot}"
        robot = self

        class CheckedSubscriber(ROS2Subscriber):
            def _listener(self, sample):                 # rmw_zenoh drops a sample without an attachment
                if not attachment_ok(sample.attachment):
                    robot.bad_attachment += 1
                    return
                seq = struct.unpack_from("<q", sample.attachment.to_bytes())[0]
                robot._seq = seq
                super()._listener(sample)

        self._seq = None
        self.sub = CheckedSubscriber(f"{ns}/cmd_vel", "geometry_msgs/msg/Twist", self.on_twist,
                                     msg_definition=DEFS["geometry_msgs/msg/Twist"],
                                     type_hash=store.hash_rihs01("geometry_msgs/msg/Twist"),
                                     node_name=f"robot{i}_driver", namespace=ns, domain_id=args.domain,
                                     router_ip=host, router_port=int(port))
        self.odom = args.odom
        ptype = "nav_msgs/msg/Odometry" if self.odom else "geometry_msgs/msg/PoseStamped"
        self.pub = ROS2Publisher(f"{ns}/odom" if self.odom else f"{ns}/pose", ptype, msg_definition=DEFS[ptype],
                                 type_hash=store.hash_rihs01(ptype),
                                 node_name=f"robot{i}_localization", namespace=ns, domain_id=args.domain,
                                 router_ip=host, router_port=int(port))

    def _advance(self, now):
        v, w = limited(self.v, self.w)
        self.x, self.y, self.th = arc(self.x, self.y, self.th, v, w, max(0.0, now - self.t))
        self.t = now

    def on_twist(self, msg):
        now = time.time()
        v, w = float(msg.linear.x), float(msg.angular.z)
        if not (math.isfinite(v) and math.isfinite(w)):
            return
        with self.lock:
            self._advance(now)
            self.v, self.w = v, w
            self.received += 1
            if self.t_first_move is None and (v != 0.0 or w != 0.0):
                self.t_first_move = now
        if self.log:
            self.log.write(json.dumps({"t": now, "v": v, "w": w, "seq": self._seq}) + "\n")

    def pose_msg(self, now):
        T = self.types
        sec = math.floor(now)
        stamp = T["builtin_interfaces/msg/Time"](sec=int(sec), nanosec=min(int((now - sec) * 1e9), 999_999_999))
        header = T["std_msgs/msg/Header"](stamp=stamp, frame_id="world")
        q = T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=math.sin(0.5 * self.th), w=math.cos(0.5 * self.th))
        p = T["geometry_msgs/msg/Point"](x=self.x, y=self.y, z=0.0)
        pose = T["geometry_msgs/msg/Pose"](position=p, orientation=q)
        if not self.odom:
            return {"header": header, "pose": pose}
        import numpy as np
        v, w = limited(self.v, self.w)
        vec = T["geometry_msgs/msg/Vector3"]
        twist = T["geometry_msgs/msg/Twist"](linear=vec(x=v, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=w))
        cov = np.zeros(36)
        return {"header": header, "child_frame_id": "base_link",
                "pose": T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=cov),
                "twist": T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=cov)}

    def run(self, stop: threading.Event):
        period = 1.0 / self.rate
        t_next = time.time()
        while not stop.is_set():
            now = time.time()
            if now < t_next:
                stop.wait(t_next - now)
                continue
            t_next += period
            if t_next < now:                             # fell behind: skip, never burst
                t_next = now + period
            if self.stop_after is not None and self.t_first_move is not None \
                    and now - self.t_first_move > self.stop_after:
                continue
            with self.lock:
                self._advance(now)
                fields = self.pose_msg(now)
            self.pub.publish(**fields)
            self.published += 1
            self.t_last_pose = now

    def close(self):
        if self.log:
            self.log.write(json.dumps({"summary": {
                "received": self.received, "bad_attachment": self.bad_attachment, "published": self.published,
                "last_pose_t": self.t_last_pose,
                "pose": [self.x, self.y, self.th], "last": [self.v, self.w]}}) + "\n")
            self.log.close()
        for e in (self.sub, self.pub):
            try:
                e.close()
            except Exception:
                pass
        self.session.close()


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--router", required=True, help="HOST:PORT of the Zenoh router")
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--robot", type=int, required=True)
    ap.add_argument("--pose", type=float, nargs=3, default=[0.0, 0.0, 0.0], metavar=("X", "Y", "THETA"))
    ap.add_argument("--rate", type=float, default=30.0, help="pose rate, Hz (the camera rate)")
    ap.add_argument("--stop-poses-after", type=float, default=None, metavar="S")
    ap.add_argument("--odom", action="store_true", help="publish nav_msgs/msg/Odometry on /robot<i>/odom instead")
    ap.add_argument("--log", default=None)
    ap.add_argument("--session-config", default=None, metavar="FILE",
                    help="Zenoh session config (ZENOH_SESSION_CONFIG_URI), e.g. mutual TLS to a secured router")
    args = ap.parse_args(argv)
    os.environ.setdefault("RUST_LOG", "error")
    if args.session_config:
        with open(args.session_config) as f:
            endpoints = json.load(f)["connect"]["endpoints"]
        os.environ["ZENOH_SESSION_CONFIG_URI"] = os.path.abspath(args.session_config)
        os.environ["ZENOH_CONFIG_OVERRIDE"] = "connect/endpoints=" + json.dumps(endpoints)
    stop = threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    robot = Robot(args)
    print(f"ros2_robot {args.robot}: up (domain {args.domain})", file=sys.stderr, flush=True)
    try:
        robot.run(stop)
    finally:
        robot.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
