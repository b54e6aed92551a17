"""The RealSense camera process of condex-hw-realsense: librealsense (through its official
Python wheel, pyrealsense2) reads Z16 depth from a D4xx camera or a librealsense recording
(.db3), and each frame goes into the cell's iceoryx2 bus as a `condex_msgs::RawDepthFrame`
(the same #[repr(C)] layout, through iceoryx2's Python bindings), waking the topic's
listeners as condex's own publishers do.

The Rust backend starts this process, reads its standard output (one JSON object a line:
"ready" with the device, the stream and the intrinsics, "error" with a message, "end" when a
recording is played out), and ends it by closing its standard input.

Per frame: the header's seq is the camera's frame number; its stamp is the frame's capture
time on this host's CLOCK_MONOTONIC (mapped from the camera's global timestamp where it has
one, else the arrival time); `device_stamp_ns` is the camera's own timestamp.
"""

import argparse
import ctypes
import datetime
import json
import os
import signal
import sys
import threading
import time

FRAME_WIDTH, FRAME_HEIGHT = 640, 480


class Header(ctypes.Structure):
    _fields_ = [("seq", ctypes.c_uint64), ("stamp_ns", ctypes.c_uint64), ("frame_id", ctypes.c_uint8 * 32)]


class RawDepthFrame(ctypes.Structure):
    """condex_msgs::RawDepthFrame (crates/condex-msgs/src/lib.rs), field for field."""

    _fields_ = [
        ("header", Header),
        ("width", ctypes.c_uint32),
        ("height", ctypes.c_uint32),
        ("depth_unit_m", ctypes.c_float),
        ("_pad", ctypes.c_uint32),
        ("device_stamp_ns", ctypes.c_uint64),
        ("data", ctypes.c_uint16 * (FRAME_WIDTH * FRAME_HEIGHT)),
    ]

    @staticmethod
    def type_name():
        return "condex_msgs::RawDepthFrame"


def say(event, **fields):
    print(json.dumps({"event": event, **fields}), flush=True)


def fail(message):
    say("error", message=message)
    sys.exit(2)


def parse_args():
    p = argparse.ArgumentParser(description=__doc__)
    src = p.add_mutually_exclusive_group()
    src.add_argument("--serial", help="the camera's serial number (default: the only camera attached)")
    src.add_argument("--playback", help="a librealsense recording (.db3) instead of a camera")
    p.add_argument("--list", action="store_true", help="print the attached cameras as one JSON line and exit")
    p.add_argument("--namespace", default="cell0")
    p.add_argument("--topic", default="hw/realsense/raw_depth")
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--fps", type=int, default=30)
    p.add_argument("--filters", default="", help="comma-separated: temporal, hole-filling (applied in that order)")
    p.add_argument("--hole-filling-mode", type=int, default=1, help="0 fill from left, 1 farthest from around, 2 nearest")
    p.add_argument("--playback-realtime", type=int, default=1, help="1: play a recording at its own rate, 0: as fast as read")
    p.add_argument("--intrinsics-dir", help="write the device's intrinsics with their provenance here")
    p.add_argument("--frame-timeout-ms", type=int, default=5000)
    return p.parse_args()


def list_devices(rs):
    ctx = rs.context()
    out = []
    for d in ctx.query_devices():
        info = lambda k: d.get_info(k) if d.supports(k) else ""  # noqa: E731
        out.append({
            "name": info(rs.camera_info.name),
            "serial": info(rs.camera_info.serial_number),
            "firmware": info(rs.camera_info.firmware_version),
            "usb": info(rs.camera_info.usb_type_descriptor),
        })
    return out


def depth_modes(device, rs):
    """The depth stream profiles a device (or recording) offers, as (width, height, format, fps)."""
    modes = []
    for sensor in device.query_sensors():
        for p in sensor.get_stream_profiles():
            if p.stream_type() == rs.stream.depth and p.is_video_stream_profile():
                v = p.as_video_stream_profile()
                modes.append((v.width(), v.height(), str(p.format()).split(".")[-1], p.fps()))
    return sorted(set(modes))


def start(args, rs):
    pipeline = rs.pipeline()
    config = rs.config()
    want = (args.width, args.height, "z16")
    if args.playback:
        if not os.path.isfile(args.playback):
            fail(f"the recording {args.playback} does not exist")
        config.enable_device_from_file(args.playback, repeat_playback=False)
        try:
            device = config.resolve(rs.pipeline_wrapper(pipeline)).get_device()
        except RuntimeError as e:
            fail(f"the recording {args.playback} cannot be read by librealsense: {e}")
        where = f"the recording {args.playback}"
    else:
        devices = list_devices(rs)
        if not devices:
            fail("no RealSense camera is attached: check the USB 3 cable and `rs-enumerate-devices` (librealsense's udev rules must be installed)")
        if args.serial:
            if args.serial not in [d["serial"] for d in devices]:
                fail(f"no RealSense with serial {args.serial}; attached: " + ", ".join(f"{d['name']} {d['serial']}" for d in devices))
            config.enable_device(args.serial)
        elif len(devices) > 1:
            fail("several RealSense cameras are attached (" + ", ".join(d["serial"] for d in devices) + "): give hardware.realsense.serial")
        try:
            device = config.resolve(rs.pipeline_wrapper(pipeline)).get_device()
        except RuntimeError as e:
            fail(f"the RealSense cannot be opened ({e}): is another program (realsense-viewer, a ROS driver) using it?")
        where = f"the RealSense {device.get_info(rs.camera_info.serial_number)}"
    modes = depth_modes(device, rs)
    matching = [m for m in modes if m[:3] == want]
    if not modes:
        others = ", ".join(sorted({str(p.stream_type()).split(".")[-1] + " " + str(p.format()).split(".")[-1]
                                   for s in device.query_sensors() for p in s.get_stream_profiles()})) or "nothing"
        fail(f"{where} has no depth stream (it has: {others}): record or stream the depth stream, Z16")
    if not matching:
        offered = ", ".join(f"{w}x{h} {f} {fps} fps" for w, h, f, fps in modes)
        fail(f"{where} has no {args.width}x{args.height} Z16 depth stream (it has: {offered}); "
             "set hardware.realsense.width/height to one it has, with a camera calibration of that size")
    if args.playback:
        fps = matching[0][3]
    else:
        fps = args.fps
        if not any(m[3] == fps for m in matching):
            fail(f"{where} has no {args.width}x{args.height} Z16 depth at {fps} fps (it has {sorted({m[3] for m in matching})} fps)")
        config.enable_stream(rs.stream.depth, args.width, args.height, rs.format.z16, fps)
    try:
        profile = pipeline.start(config)
    except RuntimeError as e:
        fail(f"{where} did not start streaming: {e}")
    device = profile.get_device()
    if args.playback:
        device.as_playback().set_real_time(bool(args.playback_realtime))
    return pipeline, profile, device, where, fps


def write_intrinsics(directory, info, k, depth_scale, args):
    os.makedirs(directory, exist_ok=True)
    path = os.path.join(directory, f"realsense-{info['serial']}-{k.width}x{k.height}.toml")
    source = f"the recording {args.playback}" if args.playback else "the camera"
    text = f"""# The depth intrinsics of a RealSense, as librealsense reads them from {source}.
# Written by condex-hw-realsense each time the camera starts; the [intrinsics] of the cell's
# camera calibration (calibration.camera) must match them.

[provenance]
date = "{datetime.date.today().isoformat()}"
method = "read from the device by librealsense {info['librealsense']}"
notes = "{info['name']}, serial {info['serial']}, firmware {info['firmware']}, {k.width}x{k.height} Z16, depth unit {depth_scale:.9g} m, distortion {info['distortion']} {list(k.coeffs)}"

[intrinsics]
width = {k.width}
height = {k.height}
fx = {k.fx!r}
fy = {k.fy!r}
cx = {k.ppx!r}
cy = {k.ppy!r}
"""
    tmp = path + ".tmp"
    with open(tmp, "w") as f:
        f.write(text)
    os.replace(tmp, path)
    return path


def main():
    args = parse_args()
    try:
        import pyrealsense2 as rs
    except ImportError as e:
        fail(f"pyrealsense2 does not load ({e}): run scripts/realsense/setup.sh (it installs libusb and the wheel)")
    if args.list:
        say("devices", devices=list_devices(rs))
        return
    if args.width > FRAME_WIDTH or args.height > FRAME_HEIGHT:
        fail(f"{args.width}x{args.height} is larger than a RawDepthFrame holds ({FRAME_WIDTH}x{FRAME_HEIGHT})")
    import iceoryx2 as iox2

    pipeline, profile, device, where, fps = start(args, rs)
    stream = profile.get_stream(rs.stream.depth).as_video_stream_profile()
    k = stream.get_intrinsics()
    depth_scale = device.first_depth_sensor().get_depth_scale()
    info = {
        k2: device.get_info(getattr(rs.camera_info, v)) if device.supports(getattr(rs.camera_info, v)) else ""
        for k2, v in [("name", "name"), ("serial", "serial_number"), ("firmware", "firmware_version")]
    }
    info["librealsense"] = rs.__version__ if hasattr(rs, "__version__") else "2.x"
    info["distortion"] = str(k.model).split(".")[-1]
    intrinsics_file = write_intrinsics(args.intrinsics_dir, info, k, depth_scale, args) if args.intrinsics_dir else None

    filters = []
    for name in [f for f in args.filters.split(",") if f]:
        if name == "temporal":
            filters.append(rs.temporal_filter())
        elif name == "hole-filling":
            hf = rs.hole_filling_filter()
            hf.set_option(rs.option.holes_fill, args.hole_filling_mode)
            filters.append(hf)
        else:
            fail(f"unknown filter {name!r}: give temporal and/or hole-filling")

    iox2.set_log_level(iox2.LogLevel.Error)  # as condex_bus does
    node = iox2.NodeBuilder.new().name(iox2.NodeName.new(f"{args.namespace}/realsense")).create(iox2.ServiceType.Ipc)
    topic = f"{args.namespace}/{args.topic}"
    # The same service attributes as condex_bus opens a frame topic with.
    service = (
        node.service_builder(iox2.ServiceName.new(topic))
        .publish_subscribe(RawDepthFrame)
        .max_publishers(16).max_subscribers(16).max_nodes(32)
        .subscriber_max_buffer_size(2).subscriber_max_borrowed_samples(2)
        .history_size(1).enable_safe_overflow(True)
        .open_or_create()
    )
    publisher = service.publisher_builder().create()
    events = node.service_builder(iox2.ServiceName.new(topic + "/event")).event().max_notifiers(8).max_listeners(16).max_nodes(32).open_or_create()
    notifier = events.notifier_builder().create()

    say("ready", device=where, name=info["name"], serial=info["serial"], firmware=info["firmware"],
        width=k.width, height=k.height, fps=fps, depth_unit_m=depth_scale,
        intrinsics=[k.fx, k.fy, k.ppx, k.ppy], distortion=info["distortion"], coeffs=list(k.coeffs),
        intrinsics_file=intrinsics_file, filters=[f for f in args.filters.split(",") if f], topic=topic)

    # The parent ends this process by closing standard input (a Ctrl-C is the parent's to
    # handle: it reaches this process too, in the same process group).
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    stop = threading.Event()
    threading.Thread(target=lambda: (sys.stdin.read(), stop.set()), daemon=True).start()

    try:
        stream_frames(args, rs, pipeline, device, where, publisher, notifier, filters, k, stop)
    finally:
        pipeline.stop()


def stream_frames(args, rs, pipeline, device, where, publisher, notifier, filters, k, stop):
    frame_id = (ctypes.c_uint8 * 32)(*b"camera_depth_optical_frame".ljust(32, b"\0"))
    n = k.width * k.height
    playback = device.as_playback() if args.playback else None
    last_frame = time.monotonic()
    while not stop.is_set():
        ok, frames = pipeline.try_wait_for_frames(100)
        if not ok:
            if playback is not None and playback.current_status() == rs.playback_status.stopped:
                say("end", device=where)
                return
            if time.monotonic() - last_frame > args.frame_timeout_ms / 1000:
                fail(f"{where}: no frame in {args.frame_timeout_ms} ms (a USB 2 link or a loose cable?)")
            continue
        last_frame = time.monotonic()
        depth = frames.get_depth_frame()
        if not depth:
            continue
        # Both clocks at once, before the filters take their time.
        arrived_ns, arrived_wall_ns = time.clock_gettime_ns(time.CLOCK_MONOTONIC), time.time_ns()
        ts_ms = depth.get_timestamp()
        domain = depth.get_frame_timestamp_domain()
        if playback is None and domain in (rs.timestamp_domain.global_time, rs.timestamp_domain.system_time):
            # The camera's clock mapped onto the host's wall clock: move it onto CLOCK_MONOTONIC
            # (a capture cannot be after its arrival, nor a second before it).
            stamp_ns = arrived_ns - (arrived_wall_ns - int(ts_ms * 1e6))
            stamp_ns = min(max(stamp_ns, arrived_ns - 1_000_000_000), arrived_ns)
        else:
            # A recording's timestamps are of the day it was recorded: its arrival here.
            stamp_ns = arrived_ns
        # The camera's own clock: its sensor timestamp (us) where the frame carries it, else a
        # hardware-clock timestamp, else none.
        if depth.supports_frame_metadata(rs.frame_metadata_value.sensor_timestamp):
            device_ns = depth.get_frame_metadata(rs.frame_metadata_value.sensor_timestamp) * 1000
        elif domain == rs.timestamp_domain.hardware_clock:
            device_ns = int(ts_ms * 1e6)
        else:
            device_ns = 0
        for f in filters:
            depth = f.process(depth).as_depth_frame()
        sample = publisher.loan_uninit()
        msg = sample.payload().contents
        ctypes.memset(ctypes.addressof(msg), 0, ctypes.sizeof(RawDepthFrame) - ctypes.sizeof(msg.data))
        msg.header.seq = depth.get_frame_number()
        msg.header.stamp_ns = stamp_ns
        msg.header.frame_id = frame_id
        msg.width, msg.height = depth.get_width(), depth.get_height()
        msg.depth_unit_m = depth.get_units()
        msg.device_stamp_ns = max(0, int(device_ns))
        data = depth.get_data()
        ctypes.memmove(ctypes.addressof(msg.data), memoryview(data).tobytes(), 2 * n)
        if n < FRAME_WIDTH * FRAME_HEIGHT:
            ctypes.memset(ctypes.addressof(msg.data) + 2 * n, 0, 2 * (FRAME_WIDTH * FRAME_HEIGHT - n))
        sample.assume_init().send()
        notifier.notify()


if __name__ == "__main__":
    main()
