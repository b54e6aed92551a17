"""Checks the gripper model (serve.py) against what others wrote of the Robotiq register map.

1. The manual's own RTU example frames: each request, sent byte for byte, must bring back the
   manual's answer byte for byte (CRC included) at the same step of its example sequence.
2. pyrobotiqgripper, an independent Python driver: it activates the model, opens it, closes
   it on nothing and on an object, and must read the positions and object states the
   register map gives.

Usage: check_drivers.py (it starts serve.py beside itself on a free loopback port). Exits
non-zero, naming the step, on any difference.
"""

import os
import socket
import subprocess
import sys
import time

import pyrobotiqgripper as rq

here = os.path.dirname(os.path.abspath(__file__))
model = subprocess.Popen(
    [sys.executable, os.path.join(here, "serve.py"), "--port", "0", "--activation-s", "0.3"],
    stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True,
)
ready = model.stdout.readline().split()
if ready[:2] != ["listening", "on"]:
    sys.exit(f"FAILED: serve.py did not start ({ready})")
host, port = ready[2].rsplit(":", 1)
port = int(port)


def tell_model(line):
    model.stdin.write(line + "\n")
    model.stdin.flush()


def fail(what):
    print(f"FAILED: {what}", file=sys.stderr, flush=True)
    model.kill()
    sys.exit(1)


def exchange(sock, request_hex):
    sock.sendall(bytes.fromhex(request_hex))
    sock.settimeout(1.0)
    answer = b""
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        try:
            chunk = sock.recv(256)
        except socket.timeout:
            break
        if not chunk:
            break
        answer += chunk
        # Every answer here is at most 11 bytes; wait briefly for the rest of a frame.
        sock.settimeout(0.05)
    return answer.hex(" ").upper()


# --- 1. The manual's example frames ------------------------------------------------------
with socket.create_connection((host, port)) as s:
    steps = [
        # Activation: clear rACT, then set it (function 16 at 0x03E8, three registers).
        ("09 10 03 E8 00 03 06 00 00 00 00 00 00 73 30", "09 10 03 E8 00 03 01 30"),
        ("09 10 03 E8 00 03 06 01 00 00 00 00 00 72 E1", "09 10 03 E8 00 03 01 30"),
        # Read the gripper status (function 3, one register) while the activation runs.
        ("09 03 07 D0 00 01 85 CF", "09 03 02 11 00 55 D5"),
    ]
    for request, expected in steps:
        got = exchange(s, request)
        if got != expected:
            fail(f"manual frame {request}: answered {got}, the manual gives {expected}")
    time.sleep(0.5)
    got = exchange(s, "09 03 07 D0 00 01 85 CF")
    if got != "09 03 02 31 00 4C 15":
        fail(f"activation complete: answered {got}, the manual gives 09 03 02 31 00 4C 15")
    # Close at full speed and force; the write is acknowledged as the manual shows.
    got = exchange(s, "09 10 03 E8 00 03 06 09 00 00 FF FF FF 42 29")
    if got != "09 10 03 E8 00 03 01 30":
        fail(f"close request: answered {got}")
    # While the fingers move: status 0x39 (gACT, gGTO, gSTA 3, gOBJ 0), request echo 0xFF.
    got = exchange(s, "09 04 07 D0 00 03 B1 CE").split()
    if got[:3] != ["09", "04", "06"] or got[3] != "39" or got[6] != "FF":
        fail(f"status while closing: {' '.join(got)}")
print("manual frames: identical", flush=True)

# --- 2. pyrobotiqgripper ------------------------------------------------------------------
g = rq.RobotiqGripper(connection_type=rq.GRIPPER_MODE_RTU_VIA_TCP, tcp_host=host, tcp_port=port, device_id=9)
g.activate()
if not g.isActivated():
    fail("pyrobotiqgripper: not activated after activate()")
g.open()
opened = g.position()
g.close()
closed = g.position()
if g.objectDetection() != rq.GOBJ_AT_POSITION:
    fail(f"pyrobotiqgripper: closing on nothing reports gOBJ {g.objectDetection()}, not 3")
print(f"pyrobotiqgripper: open at {opened}, closed on nothing at {closed}", flush=True)
if not (opened <= 10 and closed >= 200):
    fail(f"pyrobotiqgripper: open {opened} / closed {closed} are not the model's 3 / 228")
g.open()
tell_model("object 30")  # a 30 mm object between the fingers
time.sleep(0.2)
g.close()
held = g.position()
if g.objectDetection() != rq.GOBJ_DETECTED_WHILE_CLOSING:
    fail(f"pyrobotiqgripper: closing on the object reports gOBJ {g.objectDetection()}, not 2")
width_mm = 85.0 * (closed - held) / (closed - opened)
print(f"pyrobotiqgripper: stopped on the object at {held} ({width_mm:.1f} mm by the open/closed counts)", flush=True)
if abs(width_mm - 30.0) > 2.5:
    fail(f"pyrobotiqgripper: the object reads {width_mm:.1f} mm wide, not 30 mm")
g.open()
model.kill()
print("checks passed", flush=True)
