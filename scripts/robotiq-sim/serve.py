"""A register-level model of a Robotiq 2F-85 (or 2F-140) gripper, on pymodbus.

It answers Modbus RTU frames (the gripper's own framing and CRC) over TCP on loopback, or on
a serial device (a pseudo-terminal), as slave 9. The registers follow Robotiq's manual:
three command registers from 0x03E8 (rACT, rGTO, rPR, rSP, rFR), three status registers from
0x07D0 (gACT, gGTO, gSTA, gOBJ, gFLT, gPR, gPO, gCU), readable with functions 3, 4 and 23.

The fingers move at the requested speed over the stroke, from the fully-open count to the
fully-closed count; an object of a set width stops them when closing (gOBJ 2), nothing stops
them at the requested position or a software limit (gOBJ 3). The activation (a rising edge of
rACT) takes --activation-s; an action without it is fault 0x07.

The test drives it through lines on standard input:
  object MM | object none   an object of MM mm between the fingers from now on, or none
  fault CODE                raise a gFLT fault (hex or decimal); a major one stops the fingers
  mute | unmute             stop answering (the requests time out), or answer again
  corrupt N                 send the next N answers with a wrong CRC
It prints one line, "listening on HOST:PORT" or "listening on DEVICE", once it serves.
"""

import argparse
import asyncio
import os
import socket
import sys
import threading
import time
import tty

from pymodbus.constants import ExcCodes
from pymodbus.framer import FramerType
from pymodbus.server import ModbusSerialServer, ModbusTcpServer
from pymodbus.simulator import DataType, SimData, SimDevice

COMMAND, STATUS = 0x03E8, 0x07D0
MODELS = {
    # stroke (mm), speed at rSP 0 and 255 (mm/s), force at rFR 0 and 255 (N)
    "2f-85": (85.0, 20.0, 150.0, 20.0, 235.0),
    "2f-140": (140.0, 30.0, 250.0, 10.0, 125.0),
}
MAJOR_FAULTS = range(0x0A, 0x10)


class Gripper:
    """The gripper's state, advanced lazily to the time of each request."""

    def __init__(self, args):
        self.stroke_mm, self.v_lo, self.v_hi, _, _ = MODELS[args.model]
        self.open_count, self.closed_count = args.open_count, args.closed_count
        self.activation_s = args.activation_s
        self.object_mm = args.object_width_mm
        self.rACT = self.rGTO = self.rPR = self.rSP = self.rFR = 0
        self.gSTA = 0  # 0 reset, 1 activating, 3 active
        self.gOBJ = 0
        self.gFLT = 0
        self.position = float(args.open_count)
        self.activation_done_at = None
        self.moving = False
        self.last = time.monotonic()
        self.muted = False
        self.corrupt = 0

    def count_of_mm(self, mm):
        return self.closed_count - (mm / self.stroke_mm) * (self.closed_count - self.open_count)

    def speed_counts_s(self):
        mm_s = self.v_lo + (self.v_hi - self.v_lo) * self.rSP / 255.0
        return mm_s / self.stroke_mm * (self.closed_count - self.open_count)

    def advance(self):
        now = time.monotonic()
        dt, self.last = now - self.last, now
        if self.gSTA == 1 and now >= self.activation_done_at:
            self.gSTA = 3
            self.position = float(self.open_count)
            self.moving = False
        if self.gSTA != 3 or not self.rGTO or self.gFLT in MAJOR_FAULTS or not self.moving:
            return
        target = min(max(self.rPR, self.open_count), self.closed_count)
        step = self.speed_counts_s() * dt
        if target > self.position:  # closing
            contact = self.count_of_mm(self.object_mm) if self.object_mm is not None else None
            if contact is not None and self.position <= contact <= target and self.position + step >= contact:
                # The fingers stop on the object, squeezing it a little harder with more force.
                self.position = min(contact + 0.5 + 1.5 * self.rFR / 255.0, target)
                self.gOBJ, self.moving = 2, False
            elif self.position + step >= target:
                self.position, self.gOBJ, self.moving = float(target), 3, False
            else:
                self.position += step
                self.gOBJ = 0
        else:
            if self.position - step <= target:
                self.position, self.gOBJ, self.moving = float(target), 3, False
            else:
                self.position -= step
                self.gOBJ = 0

    def write(self, regs):
        """Takes the three command registers."""
        action = regs[0] >> 8
        rACT, rGTO = action & 0x01, (action >> 3) & 0x01
        rPR, rSP, rFR = regs[1] & 0xFF, regs[2] >> 8, regs[2] & 0xFF
        if rACT and not self.rACT:  # a rising edge starts the activation and clears faults
            self.gSTA, self.gFLT = 1, 0
            self.activation_done_at = time.monotonic() + self.activation_s
        if not rACT:
            self.gSTA, self.moving = 0, False
            if self.gFLT not in MAJOR_FAULTS:
                self.gFLT = 0
        if rGTO and not rACT:
            self.gFLT = 0x07
        elif rGTO and self.gSTA == 1:
            self.gFLT = 0x05
        elif rGTO and self.gSTA == 3 and self.gFLT in (0x05, 0x07):
            self.gFLT = 0
        if rGTO and (not self.rGTO or rPR != self.rPR or not self.moving and self.gOBJ == 0):
            self.moving, self.gOBJ = True, 0
        if not rGTO:
            self.moving = False
        self.rACT, self.rGTO, self.rPR, self.rSP, self.rFR = rACT, rGTO, rPR, rSP, rFR

    def status(self):
        gOBJ = self.gOBJ if self.rGTO else 0
        status = self.rACT | (self.rGTO << 3) | (self.gSTA << 4) | (gOBJ << 6)
        if self.moving:
            current = 0x10
        elif gOBJ == 2:
            current = 2 + round(40 * self.rFR / 255)
        else:
            current = 0
        return [status << 8, (self.gFLT << 8) | self.rPR, (round(self.position) << 8) | current]


def build(args):
    g = Gripper(args)

    async def action(function_code, start_address, address, count, registers, set_values):
        while g.muted:
            await asyncio.sleep(0.01)
        g.advance()
        cmd, sts = COMMAND - start_address, STATUS - start_address
        if set_values is not None:
            if not (COMMAND <= address and address + count <= COMMAND + 3):
                return ExcCodes.ILLEGAL_ADDRESS  # the status registers are read-only
            new = list(registers[cmd : cmd + 3])
            new[address - COMMAND : address - COMMAND + count] = list(set_values)
            g.write(new)
        registers[sts : sts + 3] = g.status()
        return None

    simdata = [
        SimData(COMMAND, count=3, values=0, datatype=DataType.REGISTERS),
        SimData(STATUS, count=3, values=0, datatype=DataType.REGISTERS),
    ]
    device = SimDevice(id=args.slave, simdata=simdata, action=action)

    def trace_packet(sending, data):
        if not sending and data and data[0] != args.slave:
            return b""  # another slave's frame: on an RS485 bus nobody answers it
        if sending and g.corrupt > 0:
            g.corrupt -= 1
            return data[:-1] + bytes([data[-1] ^ 0x5A])
        return data

    return g, device, trace_packet


def serve_pty(host, port):
    """A pseudo-terminal whose bytes go to and from the TCP server: its path is a serial device
    for the client (termios settings and all), the frames the same RTU frames."""
    master, slave = os.openpty()
    path = os.ttyname(slave)
    tty.setraw(master)
    link = socket.create_connection((host, port))

    def pump_from_pty():
        while True:
            try:
                data = os.read(master, 256)
            except OSError:  # the client closed the device: wait for the next open
                time.sleep(0.01)
                continue
            link.sendall(data)

    def pump_to_pty():
        while data := link.recv(256):
            os.write(master, data)

    threading.Thread(target=pump_from_pty, daemon=True).start()
    threading.Thread(target=pump_to_pty, daemon=True).start()
    return path


def apply(g, line):
    """Applies one line of the test's commands."""
    words = line.split()
    g.advance()
    match words:
        case []:
            pass
        case ["object", "none"]:
            g.object_mm = None
        case ["object", mm]:
            g.object_mm = float(mm)
        case ["fault", code]:
            g.gFLT = int(code, 0)
            if g.gFLT in MAJOR_FAULTS:
                g.moving = False
        case ["mute"]:
            g.muted = True
        case ["unmute"]:
            g.muted = False
        case ["corrupt", n]:
            g.corrupt = int(n)
        case _:
            print(f"unknown command: {line.strip()}", file=sys.stderr, flush=True)


def read_commands(g, loop):
    """Standard input, on a thread (it may be a pipe, a file or /dev/null)."""
    for line in sys.stdin:
        loop.call_soon_threadsafe(apply, g, line)


async def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=5020, help="TCP port (0: any free one)")
    p.add_argument("--serial", help="serve on this serial device instead of TCP")
    p.add_argument("--pty", action="store_true", help="also serve on a new pseudo-terminal (a serial device path for the client)")
    p.add_argument("--model", choices=sorted(MODELS), default="2f-85")
    p.add_argument("--slave", type=int, default=9)
    p.add_argument("--open-count", type=int, default=3)
    p.add_argument("--closed-count", type=int, default=228)
    p.add_argument("--activation-s", type=float, default=1.0)
    p.add_argument("--object-width-mm", type=float, default=None)
    args = p.parse_args()
    if args.host not in ("127.0.0.1", "localhost", "::1"):
        p.error("the model serves on loopback only")
    g, device, trace_packet = build(args)
    if args.serial:
        server = ModbusSerialServer(
            device, framer=FramerType.RTU, port=args.serial, baudrate=115200, bytesize=8, parity="N", stopbits=1,
            ignore_missing_devices=True, trace_packet=trace_packet,
        )
    else:
        server = ModbusTcpServer(
            device, framer=FramerType.RTU, address=(args.host, args.port), ignore_missing_devices=True,
            trace_packet=trace_packet,
        )
    await server.serve_forever(background=True)
    if args.serial:
        where = args.serial
    else:
        sock = server.transport.sockets[0] if hasattr(server.transport, "sockets") else server.transport.get_extra_info("socket")
        where = "%s:%d" % sock.getsockname()[:2]
    if args.pty:
        where = serve_pty(*sock.getsockname()[:2])
    print(f"listening on {where}", flush=True)
    threading.Thread(target=read_commands, args=(g, asyncio.get_running_loop()), daemon=True).start()
    await server.serving


if __name__ == "__main__":
    asyncio.run(main())
