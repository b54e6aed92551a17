#!/usr/bin/env python3
"""Check a franka-sim server on 127.0.0.1 with Franka's own client, pylibfranka 0.21.3.

1. raw FCI Connect handshake (stdlib only) -> the protocol version the server reports
2. franka::Robot: read a state (q, robot_mode, errors)
3. joint-position motion: 300 ms hold, then a 1 s smooth 0.1 rad move of joint 4,
   motion_finished=True on the last cycle
4. franka::Gripper on 1338: homing, move, grasp, read_once

Usage: venv/bin/python check_pylibfranka.py [--host 127.0.0.1] [--grasp-width 0.02]
Exit code 0 = every step passed.
"""
import argparse
import math
import socket
import struct
import sys
import time

import pylibfranka as plf

FCI_PORT = 1337
LIBFRANKA_PROTOCOL = 10  # research_interface::robot::kVersion for libfranka >= 0.18


def probe_protocol_version(host: str, timeout: float = 5.0):
    """Send a v10 Connect, return (status, server_version, state_datagram_bytes)."""
    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind((host, 0))
    udp.settimeout(timeout)
    with socket.create_connection((host, FCI_PORT), timeout=timeout) as tcp:
        # MessageHeader{uint32 command=kConnect(0), uint32 command_id, uint32 size}
        # + Connect::Request{uint16 version, uint16 udp_port}
        tcp.sendall(struct.pack("<IIIHH", 0, 1, 16, LIBFRANKA_PROTOCOL, udp.getsockname()[1]))
        hdr = b""
        while len(hdr) < 12:
            hdr += tcp.recv(12 - len(hdr))
        _cmd, _cid, size = struct.unpack("<III", hdr)
        body = b""
        while len(body) < size - 12:
            body += tcp.recv(size - 12 - len(body))
        status, version = struct.unpack("<BH", body[:3])
        datagram, _ = udp.recvfrom(65535)
    udp.close()
    return status, version, len(datagram)


def fmt(values, n=4):
    return "[" + ", ".join(f"{v:+.{n}f}" for v in values) + "]"


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--host", default="127.0.0.1")
    ap.add_argument("--grasp-width", type=float, default=0.02)
    args = ap.parse_args()
    ok = True

    # 1. protocol version ---------------------------------------------------
    status, version, nbytes = probe_protocol_version(args.host)
    print(f"[fci] Connect status={status} (0=kSuccess) server protocol version={version}, "
          f"first RobotState datagram {nbytes} bytes")
    ok &= status == 0 and version == LIBFRANKA_PROTOCOL
    time.sleep(0.2)  # the probe held the single FCI client slot; let the server recycle it

    # 2. robot state ----------------------------------------------------------
    print(f"[robot] pylibfranka {plf.__version__}: connecting to {args.host}")
    t0 = time.monotonic()
    robot = plf.Robot(args.host, plf.RealtimeConfig.kIgnore)
    print(f"[robot] connected in {time.monotonic() - t0:.3f}s")
    state = robot.read_once()
    print(f"[robot] robot_mode={state.robot_mode} time={state.time.to_sec():.3f}s")
    print(f"[robot] q    ={fmt(state.q)}")
    print(f"[robot] q_d  ={fmt(state.q_d)}")
    print(f"[robot] O_T_EE translation={fmt(state.O_T_EE[12:15])}")
    print(f"[robot] current_errors: {bool(state.current_errors)} ({state.current_errors})")
    ok &= state.robot_mode == plf.RobotMode.Idle

    # 3. joint position motion ------------------------------------------------
    robot.set_collision_behavior([20.0] * 7, [20.0] * 7, [20.0] * 6, [20.0] * 6)
    hold_s, move_s, amp = 0.3, 1.0, 0.1
    ctrl = robot.start_joint_position_control(plf.ControllerMode.JointImpedance)
    st, period = ctrl.readOnce()
    q0 = list(st.q_d)
    t, cycles, min_rate = 0.0, 0, 1.0
    t_wall = time.monotonic()
    while True:
        st, period = ctrl.readOnce()
        t += period.to_sec()
        cycles += 1
        if cycles > 100:
            min_rate = min(min_rate, st.control_command_success_rate)
        s = min(max(t - hold_s, 0.0) / move_s, 1.0)
        q = list(q0)
        q[3] += amp * 0.5 * (1.0 - math.cos(math.pi * s))
        cmd = plf.JointPositions(q)
        done = t >= hold_s + move_s
        cmd.motion_finished = done
        ctrl.writeOnce(cmd)
        if done:
            break
    wall = time.monotonic() - t_wall
    st = robot.read_once()
    dq4 = st.q[3] - q0[3]
    print(f"[motion] {cycles} cycles, {t:.3f}s robot time, {wall:.3f}s wall, "
          f"min control_command_success_rate={min_rate:.2f}")
    print(f"[motion] after: robot_mode={st.robot_mode} q4 moved {dq4:+.4f} rad (cmd {amp:+.4f}), "
          f"errors={bool(st.current_errors)} last_motion_errors={bool(st.last_motion_errors)}")
    print(f"[motion] q    ={fmt(st.q)}")
    ok &= st.robot_mode == plf.RobotMode.Idle and abs(dq4 - amp) < 0.01

    # 4. gripper --------------------------------------------------------------
    gripper = plf.Gripper(args.host)
    print(f"[gripper] server_version={gripper.server_version()}")
    print(f"[gripper] homing -> {gripper.homing()}")
    g = gripper.read_once()
    print(f"[gripper] width={g.width:.4f} max_width={g.max_width:.4f} "
          f"is_grasped={g.is_grasped} temperature={g.temperature}")
    print(f"[gripper] move(0.05, 0.1) -> {gripper.move(0.05, 0.1)}; width={gripper.read_once().width:.4f}")
    grasped = gripper.grasp(args.grasp_width, 0.1, 20.0, 0.005, 0.005)
    g = gripper.read_once()
    print(f"[gripper] grasp({args.grasp_width}, 0.1, 20 N, eps 0.005/0.005) -> {grasped}; "
          f"width={g.width:.4f} is_grasped={g.is_grasped}")
    try:
        gripper.move(0.2, 0.1)
        print("[gripper] move(0.2) unexpectedly accepted")
        ok = False
    except plf.CommandException as exc:
        print(f"[gripper] move(0.2) outside stroke -> CommandException: {exc}")
    print(f"[gripper] homing -> {gripper.homing()}; width={gripper.read_once().width:.4f}")
    del gripper
    del robot

    print("RESULT:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
