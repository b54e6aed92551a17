"""An independent ROS 2 peer on rmw_zenoh for condex's tests: eclipse-zenoh 1.10.2 for the
router and the session, zenoh-ros2-sdk 0.1.8 for ROS 2 publishers, subscribers and graph
queries (its own keys, liveliness tokens, attachments and RIHS01 hashes), rosbags 0.11.9 for
the Jazzy message definitions and the CDR codec. Nothing here reads condex's code or files.

    peer.py router --port P               a zenoh router on tcp/127.0.0.1:P (rmw_zenohd's role)
    peer.py graph --port P --node N       `ros2 node list` / `ros2 topic list` / `topic info -v`
    peer.py listen --port P --topic T --type TYPE --count N
    peer.py camera --port P --depth FILE --width W --height H --fx .. --fy .. --cx .. --cy ..
    peer.py garbage --port P --topic T --type TYPE
    peer.py controller --port P [--speed-scaling PCT] [--stall-after S] [--reject]
                                          a UR5e's ur_robot_driver with its scaled trajectory controller

Each prints JSON lines on stdout (`{"event": "ready"}` once set up) and runs until it is done
or its stdin closes. The SDK is given the Jazzy definitions from rosbags (a folder of .msg
files), so it never tries to fetch them from git.
"""

import argparse
import json
import struct
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np
from rosbags.typesys import get_types_from_msg
import zenoh

from jazzy_msgs import STORE, TYPES, write_msgs

MSG_DIR = Path(tempfile.mkdtemp(prefix="ros2-peer-msgs-"))
write_msgs(MSG_DIR, TYPES)

import zenoh_ros2_sdk  # noqa: E402  (after the definitions exist)
from zenoh_ros2_sdk import ROS2Publisher, ROS2Subscriber, get_message_class, get_registry, get_topic_info, get_topic_names_and_types  # noqa: E402
from zenoh_ros2_sdk.attachment import Attachment  # noqa: E402
from zenoh_ros2_sdk.session import ZenohSession  # noqa: E402
from zenoh_ros2_sdk.utils import ros2_to_dds_type  # noqa: E402

get_registry(str(MSG_DIR))


def emit(**fields) -> None:
    print(json.dumps(fields), flush=True)


def stdin_closed() -> threading.Event:
    done = threading.Event()

    def watch():
        sys.stdin.read()
        done.set()

    threading.Thread(target=watch, daemon=True).start()
    return done


def to_plain(value, depth=0):
    """A rosbags message as JSON-able values (large arrays summarized)."""
    if isinstance(value, np.ndarray):
        if value.size > 64:
            return {"len": int(value.size), "dtype": str(value.dtype), "min": float(value.min()), "max": float(value.max())}
        return value.tolist()
    if isinstance(value, (list, tuple)):
        return [to_plain(v, depth + 1) for v in value]
    if hasattr(value, "__dataclass_fields__"):
        return {k: to_plain(getattr(value, k), depth + 1) for k in value.__dataclass_fields__ if k != "__msgtype__"}
    if isinstance(value, (bytes, bytearray)):
        return {"len": len(value)}
    return value


def router(args) -> None:
    conf = zenoh.Config()
    conf.insert_json5("mode", '"router"')
    conf.insert_json5("listen/endpoints", json.dumps([f"tcp/127.0.0.1:{args.port}"]))
    conf.insert_json5("scouting/multicast/enabled", "false")
    session = zenoh.open(conf)
    emit(event="ready", zid=str(session.info.zid()))
    stdin_closed().wait()
    session.close()


def graph(args) -> None:
    """`ros2 node list`, `ros2 topic list` and `ros2 topic info --verbose` through the SDK's graph
    queries, repeated until `--node` is seen with every topic it lists answered (each query is a
    liveliness query of its own, and on a loaded machine one may miss a token another saw)."""
    session = ZenohSession.get_instance("127.0.0.1", args.port)
    deadline = time.monotonic() + args.timeout
    while True:
        nodes = sorted(
            {
                str(r.ok.key_expr).split("/")[8]
                for r in session.session.liveliness().get(f"@ros2_lv/{args.domain}/*/*/*/NN/**", timeout=1.0)
                if r.ok is not None
            }
        )
        topics = get_topic_names_and_types(domain_id=args.domain, router_port=args.port, timeout=1.0)
        info = {}
        for name, _ in topics:
            t = get_topic_info(name, domain_id=args.domain, router_port=args.port, timeout=1.0, verbose=True)
            if t is None:
                info = None
                break
            info[name] = [
                {"node": p.node_name, "namespace": p.node_namespace, "type": p.topic_type, "hash": p.type_hash, "qos": p.qos}
                for p in t.publishers
            ]
        listed = {name for name, _ in topics}
        if (args.node in nodes and info is not None and listed.issuperset(args.expect_topic)) or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    emit(event="graph", nodes=nodes, topics=topics, publishers=info or {})


def listen(args) -> None:
    """Raw samples on the topic's rmw_zenoh key, decoded by rosbags, attachments by the SDK.
    `--msg FILE` registers a package's own definition first (as a lab installs condex_msgs):
    FILE is <package>/msg/<Name>.msg."""
    for path in args.msg:
        p = Path(path)
        STORE.register(get_types_from_msg(p.read_text(), f"{p.parent.parent.name}/msg/{p.stem}"))
    session = ZenohSession.get_instance("127.0.0.1", args.port)
    key = f"{args.domain}/{args.topic.strip('/')}/{ros2_to_dds_type(args.type)}/{STORE.hash_rihs01(args.type)}"
    got = []
    done = threading.Event()

    def on_sample(sample):
        if done.is_set():
            return
        payload = sample.payload.to_bytes()
        a = sample.attachment
        att = Attachment.from_bytes(a.to_bytes()) if a is not None else None
        msg = STORE.deserialize_cdr(payload, args.type)
        got.append(1)
        emit(
            event="message",
            key=str(sample.key_expr),
            bytes=len(payload),
            sequence=att.sequence_id if att else None,
            source_timestamp_ns=att.timestamp_ns if att else None,
            gid=att.gid.hex() if att else None,
            message=to_plain(msg),
        )
        if len(got) >= args.count:
            done.set()

    sub = session.session.declare_subscriber(key, on_sample)
    emit(event="ready", key=key)
    closed = stdin_closed()
    deadline = time.monotonic() + args.timeout
    while not done.is_set() and not closed.is_set() and time.monotonic() < deadline:
        time.sleep(0.05)
    sub.undeclare()
    emit(event="end", received=len(got))


def camera(args) -> None:
    """A depth driver: `--depth` is a raw little-endian uint16 file of millimeters (HxW),
    published as sensor_msgs/Image 16UC1 (or 32FC1 meters) with its CameraInfo, realsense2_camera's
    topic names by default."""
    ns = {"namespace": "/camera", "node_name": "camera"}
    # The SDK loads each definition and its dependencies from the registry's folder.
    image = ROS2Publisher(args.image_topic, "sensor_msgs/msg/Image", router_port=args.port, **ns)
    info = ROS2Publisher(args.info_topic, "sensor_msgs/msg/CameraInfo", router_port=args.port, **ns)
    mm = np.fromfile(args.depth, dtype="<u2").reshape(args.height, args.width)
    if args.encoding == "16UC1":
        data, step = mm.tobytes(), args.width * 2
    else:
        data, step = (mm.astype("<f4") / 1000.0).tobytes(), args.width * 4
    Time = get_message_class("builtin_interfaces/msg/Time")
    Header = get_message_class("std_msgs/msg/Header")
    Roi = get_message_class("sensor_msgs/msg/RegionOfInterest")
    k = np.array([args.fx, 0, args.cx, 0, args.fy, args.cy, 0, 0, 1], dtype=np.float64)
    p = np.array([args.fx, 0, args.cx, 0, 0, args.fy, args.cy, 0, 0, 0, 1, 0], dtype=np.float64)
    emit(event="ready", image_key=image.keyexpr, info_key=info.keyexpr)
    closed = stdin_closed()
    sent = 0
    start = time.monotonic()
    while not closed.is_set() and (args.frames == 0 or sent < args.frames):
        now = time.time_ns()
        header = Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000), frame_id="camera_depth_optical_frame")
        info.publish(
            header=header,
            height=args.height,
            width=args.width,
            distortion_model="plumb_bob",
            d=np.zeros(5),
            k=k,
            r=np.eye(3).reshape(9),
            p=p,
            binning_x=0,
            binning_y=0,
            roi=Roi(x_offset=0, y_offset=0, height=0, width=0, do_rectify=False),
        )
        image.publish(
            header=header,
            height=args.height,
            width=args.width,
            encoding=args.encoding,
            is_bigendian=0,
            step=step,
            data=np.frombuffer(data, dtype=np.uint8),
        )
        sent += 1
        time.sleep(max(0.0, start + sent / args.fps - time.monotonic()))
    emit(event="end", sent=sent)


def garbage(args) -> None:
    """What a broken or foreign peer sends on a topic: random bytes, a truncated message, the
    right payload under another type hash, and a sample without its attachment; then one good
    message, so the receiver can show it still takes good ones."""
    session = ZenohSession.get_instance("127.0.0.1", args.port)
    good_hash = STORE.hash_rihs01(args.type)
    base = f"{args.domain}/{args.topic.strip('/')}/{ros2_to_dds_type(args.type)}"
    Time = STORE.types["builtin_interfaces/msg/Time"]
    Header = STORE.types["std_msgs/msg/Header"]
    if args.type == "sensor_msgs/msg/JointState":
        msg = STORE.types[args.type](
            header=Header(stamp=Time(sec=1, nanosec=2), frame_id="base"),
            name=["a", "b"],
            position=np.array([0.1, 0.2]),
            velocity=np.array([]),
            effort=np.array([]),
        )
    else:
        raise SystemExit(f"garbage: no sample message for {args.type}")
    good = bytes(STORE.serialize_cdr(msg, args.type))
    att = Attachment(sequence_id=0, timestamp_ns=time.time_ns(), gid=bytes(range(16))).to_bytes()
    rng = np.random.default_rng(7)
    cases = [
        ("random", f"{base}/{good_hash}", rng.integers(0, 256, 64, dtype=np.uint8).tobytes(), att),
        ("truncated", f"{base}/{good_hash}", good[: len(good) // 2], att),
        ("huge-count", f"{base}/{good_hash}", good[:16] + struct.pack("<I", 0xFFFFFFF0), att),
        ("wrong-hash", f"{base}/RIHS01_{'0' * 64}", good, att),
        ("humble", f"{base}/TypeHashNotSupported", good, att),
        ("no-attachment", f"{base}/{good_hash}", good, None),
        ("good", f"{base}/{good_hash}", good, att),
    ]
    emit(event="ready")
    time.sleep(args.wait)
    for name, key, payload, attachment in cases:
        if attachment is None:
            session.session.put(key, payload)
        else:
            session.session.put(key, payload, attachment=attachment)
        emit(event="sent", case=name, key=key, bytes=len(payload))
        time.sleep(0.05)
    stdin_closed().wait()

# The UR5e as ur_robot_driver describes it (ur_description's config/ur5e/joint_limits.yaml).
UR5E_JOINTS = ["shoulder_pan_joint", "shoulder_lift_joint", "elbow_joint", "wrist_1_joint", "wrist_2_joint", "wrist_3_joint"]
UR5E_POSITION_LIMIT = [2 * np.pi, 2 * np.pi, np.pi, 2 * np.pi, 2 * np.pi, 2 * np.pi]
UR5E_VELOCITY_LIMIT = np.pi
UR5E_ACCELERATION_LIMIT = np.pi


def check_trajectory(msg, limits: bool) -> str | None:
    """Why Jazzy's joint_trajectory_controller (validate_trajectory_msg), or the UR5e's limits,
    refuse the trajectory; None if they take it."""
    names = list(msg.joint_names)
    if sorted(names) != sorted(UR5E_JOINTS) or len(set(names)) != len(names):
        return f"joint names {names} are not the controller's {UR5E_JOINTS}"
    if not msg.points:
        return "empty trajectory"
    for i, pt in enumerate(msg.points):
        if len(pt.positions) != len(names):
            return f"point {i}: {len(pt.positions)} positions for {len(names)} joints"
        for field in ("velocities", "accelerations"):
            n = len(getattr(pt, field))
            if n not in (0, len(names)):
                return f"point {i}: {n} {field} for {len(names)} joints"
    end_v = msg.points[-1].velocities
    if len(end_v) and np.any(np.abs(np.asarray(end_v)) > 0.0):
        return "the last point's velocity is not zero (allow_nonzero_velocity_at_trajectory_end is false by default)"
    t = np.array([p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points])
    if np.any(np.diff(t) <= 0):
        return f"point {int(np.argmax(np.diff(t) <= 0)) + 1}: time_from_start does not increase"
    if not limits:
        return None
    order = [names.index(j) for j in UR5E_JOINTS]
    q = np.stack([np.asarray(p.positions) for p in msg.points])[:, order]
    if np.any(np.abs(q) > np.asarray(UR5E_POSITION_LIMIT) + 1e-9):
        return f"point {int(np.argmax(np.any(np.abs(q) > np.asarray(UR5E_POSITION_LIMIT) + 1e-9, axis=1)))}: outside the UR5e's position limits"
    for field, limit in (("velocities", UR5E_VELOCITY_LIMIT), ("accelerations", UR5E_ACCELERATION_LIMIT)):
        values = [np.asarray(getattr(p, field)) for p in msg.points if len(getattr(p, field))]
        if values and np.max(np.abs(np.stack(values))) > limit + 1e-6:
            return f"{field}: above the UR5e's {limit:.4f}"
    if len(t) > 1 and np.any(np.abs(np.diff(q, axis=0)) / np.diff(t)[:, None] > UR5E_VELOCITY_LIMIT * 1.01):
        return "a step between points is faster than the UR5e's velocity limit"
    return None


def controller(args) -> None:
    """ur_robot_driver for a UR5e, as far as condex meets it: /joint_states from the
    joint_state_broadcaster (the arm's six joints and a gripper joint), the speed scaling in
    percent, and the scaled_joint_trajectory_controller taking trajectory_msgs/JointTrajectory
    on its ~/joint_trajectory topic. A trajectory the controller (or the UR5e's limits) refuses
    is not executed; one it takes replaces the running one from the present state on, and is
    played by linear interpolation at the speed scaling. `--stall-after S`: the arm stops
    following S seconds into the first trajectory (blocked), as a real arm held by something."""
    ns = {"namespace": "/", "node_name": "ur_driver", "router_port": args.port}
    states = ROS2Publisher("/joint_states", "sensor_msgs/msg/JointState", **ns)
    scaling = ROS2Publisher("/speed_scaling_state_broadcaster/speed_scaling", "std_msgs/msg/Float64", **ns)
    Time = get_message_class("builtin_interfaces/msg/Time")
    Header = get_message_class("std_msgs/msg/Header")
    lock = threading.Lock()
    q = np.asarray(args.home, dtype=np.float64)
    state = {"traj": None, "t": 0.0, "count": 0, "stalled": False}

    def on_trajectory(msg):
        # "Start now" is the moment it arrived: the time spent checking it here counts.
        received = time.monotonic()
        why = check_trajectory(msg, limits=not args.no_limit_check)
        t_end = 0.0
        if msg.points:
            last = msg.points[-1].time_from_start
            t_end = last.sec + last.nanosec * 1e-9
        emit(event="trajectory", points=len(msg.points), duration_s=t_end, joint_names=list(msg.joint_names),
             accepted=why is None, why=why,
             last=[float(v) for v in msg.points[-1].positions] if msg.points else None,
             max_velocity=max((float(np.max(np.abs(p.velocities))) for p in msg.points if len(p.velocities)), default=0.0))
        if why is not None or args.reject:
            return
        order = [list(msg.joint_names).index(j) for j in UR5E_JOINTS]
        with lock:
            times = [0.0] + [p.time_from_start.sec + p.time_from_start.nanosec * 1e-9 for p in msg.points]
            points = [q.copy()] + [np.asarray(p.positions, dtype=np.float64)[order] for p in msg.points]
            state["traj"] = (np.asarray(times), np.stack(points))
            state["t"] = (time.monotonic() - received) * args.speed_scaling / 100.0
            state["count"] += 1

    sub = ROS2Subscriber("/scaled_joint_trajectory_controller/joint_trajectory", "trajectory_msgs/msg/JointTrajectory", on_trajectory, **ns)
    emit(event="ready")
    closed = stdin_closed()
    period = 1.0 / args.rate
    next_tick = time.monotonic()
    ticks = 0
    while not closed.is_set():
        dq = np.zeros(6)
        with lock:
            traj = state["traj"]
            if traj is not None and not state["stalled"]:
                times, points = traj
                state["t"] = min(state["t"] + period * args.speed_scaling / 100.0, times[-1])
                if args.stall_after is not None and state["count"] == 1 and state["t"] >= args.stall_after:
                    state["stalled"] = True
                    emit(event="stalled", at_s=state["t"])
                new_q = np.array([np.interp(state["t"], times, points[:, j]) for j in range(6)])
                dq = (new_q - q) / period
                q = new_q
                if state["t"] >= times[-1]:
                    state["traj"] = None
                    emit(event="done", q=q.tolist())
        now = time.time_ns()
        header = Header(stamp=Time(sec=now // 1_000_000_000, nanosec=now % 1_000_000_000), frame_id="")
        states.publish(header=header, name=UR5E_JOINTS + ["robotiq_85_left_knuckle_joint"],
                       position=np.append(q, 0.0), velocity=np.append(dq, 0.0), effort=np.zeros(7))
        ticks += 1
        if ticks % max(1, int(args.rate / 10)) == 0:
            scaling.publish(data=float(args.speed_scaling))
        next_tick += period
        time.sleep(max(0.0, next_tick - time.monotonic()))
    sub.close() if hasattr(sub, "close") else None
    emit(event="end", trajectories=state["count"])


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    for name in ("router", "graph", "listen", "camera", "garbage", "controller"):
        s = sub.add_parser(name)
        s.add_argument("--port", type=int, required=True)
        s.add_argument("--domain", type=int, default=0)
        if name == "graph":
            s.add_argument("--node", required=True)
            s.add_argument("--expect-topic", action="append", default=[], help="wait until this topic is listed too")
            s.add_argument("--timeout", type=float, default=10.0)
        if name in ("listen", "garbage"):
            s.add_argument("--topic", required=True)
            s.add_argument("--type", required=True)
        if name == "listen":
            s.add_argument("--count", type=int, default=1)
            s.add_argument("--msg", action="append", default=[], help="a .msg of a package rosbags lacks")
            s.add_argument("--timeout", type=float, default=20.0)
        if name == "garbage":
            s.add_argument("--wait", type=float, default=1.0)
        if name == "controller":
            s.add_argument("--home", type=float, nargs=6, default=[0.0, -1.5708, 1.5708, -1.5708, -1.5708, 0.0])
            s.add_argument("--rate", type=float, default=125.0, help="joint states a second")
            s.add_argument("--speed-scaling", type=float, default=100.0, help="percent")
            s.add_argument("--stall-after", type=float, default=None)
            s.add_argument("--reject", action="store_true", help="take no trajectory (a controller that is not active)")
            s.add_argument("--no-limit-check", action="store_true")
        if name == "camera":
            s.add_argument("--depth", required=True)
            s.add_argument("--width", type=int, required=True)
            s.add_argument("--height", type=int, required=True)
            for k in ("fx", "fy", "cx", "cy"):
                s.add_argument(f"--{k}", type=float, required=True)
            s.add_argument("--encoding", choices=["16UC1", "32FC1"], default="16UC1")
            s.add_argument("--fps", type=float, default=15.0)
            s.add_argument("--frames", type=int, default=0, help="0: until stdin closes")
            s.add_argument("--image-topic", default="/camera/camera/depth/image_rect_raw")
            s.add_argument("--info-topic", default="/camera/camera/depth/camera_info")
    args = p.parse_args()
    {"router": router, "graph": graph, "listen": listen, "camera": camera, "garbage": garbage, "controller": controller}[args.cmd](args)


if __name__ == "__main__":
    main()
