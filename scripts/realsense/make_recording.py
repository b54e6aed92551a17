"""Writes a librealsense recording (.db3) of synthetic depth frames with known intrinsics,
through librealsense's own software device and recorder, for the RealSense backend's tests
(a recording plays back through the same librealsense code path a camera's frames take).

The scene, in raw units of --depth-unit-m: a table at --table-mm, a box of --box-mm depth
filling the center eighth of the image (its depth grows by one unit each frame, so every
frame is told apart), and a column of holes (0) at x = width / 4. Frame i (from 1) has frame
number i and a hardware-clock timestamp of 1000 + (i - 1) * 1000 / fps ms.

Usage: make_recording.py OUT.db3 [--width W --height H --fps F --frames N
       --format z16|y8 --serial S --fx --fy --cx --cy]
--format y8 writes an infrared stream instead of depth (a recording without depth).
"""

import argparse
import time

import numpy as np
import pyrealsense2 as rs

p = argparse.ArgumentParser()
p.add_argument("out")
p.add_argument("--width", type=int, default=640)
p.add_argument("--height", type=int, default=480)
p.add_argument("--fps", type=int, default=30)
p.add_argument("--frames", type=int, default=30)
p.add_argument("--format", choices=["z16", "y8"], default="z16")
p.add_argument("--serial", default="SYNTH0001")
p.add_argument("--fx", type=float, default=612.5)
p.add_argument("--fy", type=float, default=611.5)
p.add_argument("--cx", type=float, default=318.25)
p.add_argument("--cy", type=float, default=241.75)
p.add_argument("--depth-unit-m", type=float, default=0.001)
p.add_argument("--table-mm", type=int, default=600)
p.add_argument("--box-mm", type=int, default=550)
a = p.parse_args()

W, H = a.width, a.height
device = rs.software_device()
sensor = device.add_sensor("Stereo Module")
k = rs.intrinsics()
k.width, k.height, k.fx, k.fy, k.ppx, k.ppy = W, H, a.fx, a.fy, a.cx, a.cy
k.model, k.coeffs = rs.distortion.brown_conrady, [0.0] * 5
stream = rs.video_stream()
if a.format == "z16":
    stream.type, stream.fmt, stream.bpp = rs.stream.depth, rs.format.z16, 2
else:
    stream.type, stream.fmt, stream.bpp = rs.stream.infrared, rs.format.y8, 1
stream.index, stream.uid, stream.width, stream.height, stream.fps, stream.intrinsics = 0, 0, W, H, a.fps, k
profile = sensor.add_video_stream(stream)
sensor.add_read_only_option(rs.option.depth_units, a.depth_unit_m)
device.register_info(rs.camera_info.name, "Intel RealSense D435 (synthetic)")
device.register_info(rs.camera_info.serial_number, a.serial)
device.register_info(rs.camera_info.firmware_version, "5.16.0.1")

recorder = rs.recorder(a.out, device)
queue = rs.frame_queue(a.frames + 1)
sensor.open(profile)
sensor.start(queue)
for i in range(1, a.frames + 1):
    if a.format == "z16":
        img = np.full((H, W), a.table_mm, np.uint16)
        img[H * 7 // 16 : H * 9 // 16, W * 7 // 16 : W * 9 // 16] = a.box_mm + i
        img[:, W // 4] = 0
    else:
        img = np.full((H, W), 128, np.uint8)
    f = rs.software_video_frame()
    f.pixels = img
    f.bpp = stream.bpp
    f.stride = W * stream.bpp
    f.timestamp = 1000.0 + (i - 1) * 1000.0 / a.fps
    f.domain = rs.timestamp_domain.hardware_clock
    f.frame_number = i
    f.profile = profile.as_video_stream_profile()
    if a.format == "z16":
        f.depth_units = a.depth_unit_m
    sensor.on_video_frame(f)
    # The recorder stamps each frame with its arrival: write them at the stream's rate, so
    # that a playback at the recording's own pace runs at that rate too.
    time.sleep(1.0 / a.fps)
sensor.stop()
sensor.close()
del recorder
print(f"wrote {a.out}: {a.frames} frames {W}x{H} {a.format} at {a.fps} fps")
