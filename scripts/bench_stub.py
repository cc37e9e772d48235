#!/usr/bin/env python3
"""Benchmark the stub autopilot; prints figures, asserts nothing.

1. CPU used by one stub (PX4's default rates per link, LOCAL_POSITION_NED at 50 Hz) at time
   scale 1 and 10: the child's utime + stime from /proc over a fixed wall window.
   Also CPU microseconds per message sent (all frames on both links), the per-message cost
   a lockstep run pays in wall time.
2. How many stubs this machine runs at time scale 1 while every one holds its 50 Hz
   LOCAL_POSITION_NED within 10 %: N stubs, one raw UDP listener per API link (msg ids read
   from the MAVLink 2 header, no decoding), N grows until one stub falls below 45 Hz.
3. COMMAND_ACK round trip of one stub at time scale 1 (GET_MESSAGE_INTERVAL, one at a time,
   while it streams its default telemetry), p50/p99/max, against a baseline in the same run:
   the round trip of a bare Python UDP echo process (the machine's floor for a datagram to
   another Python process and back). The tests check that the ACK comes with the right result,
   not how fast; this is where the time is measured.

Usage: .venv/bin/python scripts/bench_stub.py [--window S] [--max-stubs N] (0: no fleet part)
                                              [--acks-only]
"""

from __future__ import annotations

import argparse
import os
import platform
import selectors
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from companion.exit_codes import ExitCode  # noqa: E402
from companion.mavlink.dialect import mavlink2  # noqa: E402
from tests.helpers.processes import ChildProcess, python_module  # noqa: E402

LPN_MSG_ID = 32
COMMAND_ACK_MSG_ID = 77
GET_MESSAGE_INTERVAL = 510
ECHO_SOURCE = """
import socket, sys
s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
s.bind(("127.0.0.1", 0))
print("READY", s.getsockname()[1], flush=True)
while True:
    data, addr = s.recvfrom(4096)
    s.sendto(data, addr)
"""
CLK_TCK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / CLK_TCK  # utime, stime


class Sink:
    """UDP sockets that count LOCAL_POSITION_NED frames per socket, in a thread."""

    def __init__(self, count: int) -> None:
        self.sel = selectors.DefaultSelector()
        self.socks: list[socket.socket] = []
        self.counts = [0] * count
        self.frames = 0  # every MAVLink 2 frame on every socket
        for i in range(count):
            s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            s.bind(("127.0.0.1", 0))
            s.setblocking(False)
            self.sel.register(s, selectors.EVENT_READ, i)
            self.socks.append(s)
        self._stop = False
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def port(self, i: int) -> int:
        return int(self.socks[i].getsockname()[1])

    def _run(self) -> None:
        while not self._stop:
            for key, _ in self.sel.select(0.2):
                sock: socket.socket = key.fileobj  # type: ignore[assignment]
                while True:
                    try:
                        data = sock.recv(2048)
                    except BlockingIOError:
                        break
                    if len(data) >= 10 and data[0] == 0xFD:
                        self.frames += 1
                        if (data[7] | data[8] << 8 | data[9] << 16) == LPN_MSG_ID:
                            self.counts[key.data] += 1

    def close(self) -> None:
        self._stop = True
        self.thread.join(2.0)
        for s in self.socks:
            s.close()


def start_stubs(sink: Sink, n: int, gcs_sink_port: int, time_scale: float) -> list[ChildProcess]:
    stubs: list[ChildProcess] = []
    for i in range(n):
        child = ChildProcess(python_module(
            "sim.stub", "--instance", str(i), "--api-bind", "127.0.0.1:0",
            "--api-remote", f"127.0.0.1:{sink.port(i)}", "--gcs-bind", "127.0.0.1:0",
            "--gcs-remote", f"127.0.0.1:{gcs_sink_port}", "--time-scale", str(time_scale),
            # the firmware's other default streams as shipped (PX4 ONBOARD on the API link,
            # NORMAL on the GCS link); LOCAL_POSITION_NED at the earlier baseline's 50 Hz
            # (ONBOARD's is 30) so that the count of stubs stays comparable
            "--rate", "LOCAL_POSITION_NED=50"))
        stubs.append(child)
    for child in stubs:
        child.wait_for_line("READY", 60.0)
    return stubs


def stop_all(stubs: list[ChildProcess]) -> None:
    for child in stubs:
        child.stop()


def bench_cpu(time_scale: float, window_s: float) -> tuple[float, float, float]:
    sink = Sink(2)
    try:
        stubs = start_stubs(sink, 1, sink.port(1), time_scale)
        try:
            time.sleep(2.0)
            pid = stubs[0].pid
            c0, n0, f0, t0 = cpu_s(pid), sink.counts[0], sink.frames, time.monotonic()
            time.sleep(window_s)
            c1, n1, f1, t1 = cpu_s(pid), sink.counts[0], sink.frames, time.monotonic()
        finally:
            stop_all(stubs)
    finally:
        sink.close()
    return (100.0 * (c1 - c0) / (t1 - t0), (n1 - n0) / (t1 - t0),
            1e6 * (c1 - c0) / max(f1 - f0, 1))


def bench_fleet(n: int, window_s: float) -> tuple[float, float, float]:
    sink = Sink(n + 1)
    try:
        stubs = start_stubs(sink, n, sink.port(n), 1.0)
        try:
            time.sleep(3.0)
            before, t0 = list(sink.counts), time.monotonic()
            cpu0 = sum(cpu_s(c.pid) for c in stubs)
            time.sleep(window_s)
            after, t1 = list(sink.counts), time.monotonic()
            cpu1 = sum(cpu_s(c.pid) for c in stubs)
        finally:
            stop_all(stubs)
    finally:
        sink.close()
    rates = [(after[i] - before[i]) / (t1 - t0) for i in range(n)]
    return min(rates), sum(rates) / n, 100.0 * (cpu1 - cpu0) / (t1 - t0)


def _msg_id(data: bytes) -> int:
    return data[7] | data[8] << 8 | data[9] << 16 if len(data) >= 10 and data[0] == 0xFD else -1


def _percentiles_ms(rtts_s: list[float]) -> tuple[float, float, float]:
    ordered = sorted(rtts_s)
    def at(q: float) -> float:
        return 1e3 * ordered[min(len(ordered) - 1, int(q * len(ordered)))]
    return at(0.5), at(0.99), 1e3 * ordered[-1]


def bench_echo(count: int) -> list[float]:
    """Round trips to a bare Python UDP echo process: the floor an ACK cannot beat."""
    proc = subprocess.Popen([sys.executable, "-c", ECHO_SOURCE], stdout=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout is not None
        port = int(proc.stdout.readline().split()[1])
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        sock.settimeout(2.0)
        rtts = []
        for i in range(count):
            t0 = time.perf_counter()
            sock.sendto(i.to_bytes(4, "little") * 10, ("127.0.0.1", port))
            sock.recvfrom(4096)
            rtts.append(time.perf_counter() - t0)
        sock.close()
        return rtts
    finally:
        proc.kill()
        proc.wait()


def bench_acks(count: int) -> list[float]:
    """COMMAND_ACK round trips of one stub at time scale 1, one command in flight at a time."""
    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.bind(("127.0.0.1", 0))
    sock.settimeout(2.0)
    sink = Sink(1)  # the GCS link's stream goes nowhere we read
    stub = ChildProcess(python_module(
        "sim.stub", "--instance", "0", "--api-bind", "127.0.0.1:0",
        "--api-remote", f"127.0.0.1:{sock.getsockname()[1]}", "--gcs-bind", "127.0.0.1:0",
        "--gcs-remote", f"127.0.0.1:{sink.port(0)}", "--time-scale", "1"))
    try:
        stub.wait_for_line("READY", 60.0)
        data, stub_addr = sock.recvfrom(4096)  # its first telemetry names its address
        sysid = data[5]
        mav = mavlink2.MAVLink(None, srcSystem=255, srcComponent=190)
        time.sleep(2.0)
        rtts = []
        for _ in range(count):
            frame = mav.command_long_encode(sysid, 1, GET_MESSAGE_INTERVAL, 0,
                                            LPN_MSG_ID, 0, 0, 0, 0, 0, 0).pack(mav)
            t0 = time.perf_counter()
            sock.sendto(frame, stub_addr)
            while True:
                data, _ = sock.recvfrom(4096)
                if _msg_id(data) == COMMAND_ACK_MSG_ID:
                    ack = mav.decode(bytearray(data))
                    if ack.command == GET_MESSAGE_INTERVAL and ack.result == 0:  # ACCEPTED
                        break
            rtts.append(time.perf_counter() - t0)
        return rtts
    finally:
        stub.stop()
        sink.close()
        sock.close()


def print_acks(count: int) -> None:
    print(f"COMMAND_ACK round trip, {count} GET_MESSAGE_INTERVAL one at a time, stub at time "
          f"scale 1 streaming its defaults; {platform.machine()}, Python "
          f"{platform.python_version()}, load average {os.getloadavg()[0]:.2f}")
    for label, rtts in (("baseline: bare Python UDP echo", bench_echo(count)),
                        ("stub COMMAND_ACK", bench_acks(count))):
        p50, p99, worst = _percentiles_ms(rtts)
        print(f"  {label:<32} p50 {p50:6.2f} ms  p99 {p99:6.2f} ms  max {worst:7.2f} ms")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--window", type=float, default=10.0, help="wall seconds per measure")
    parser.add_argument("--max-stubs", type=int, default=64)
    parser.add_argument("--acks", type=int, default=500, help="commands in the ACK figure")
    parser.add_argument("--acks-only", action="store_true", help="only the ACK round trip")
    args = parser.parse_args()
    print_acks(args.acks)
    if args.acks_only:
        return ExitCode.OK
    print(f"machine: {os.cpu_count()} CPUs; default rates, API + GCS links per stub")
    for scale in (1.0, 10.0):
        cpu_pct, lpn_hz, us_msg = bench_cpu(scale, args.window)
        print(f"one stub, time scale {scale:g}: CPU {cpu_pct:.1f} % of one core, "
              f"LOCAL_POSITION_NED {lpn_hz:.1f} Hz wall on the API link, "
              f"{us_msg:.0f} us CPU per message sent ({us_msg:.0f} ms per 1000)")
    best = 0
    n = 4
    while n <= args.max_stubs:
        worst, mean, cpu_pct = bench_fleet(n, args.window)
        ok = worst >= 45.0
        print(f"{n:3d} stubs at time scale 1: LOCAL_POSITION_NED min {worst:.1f} Hz, mean "
              f"{mean:.1f} Hz, stubs' CPU {cpu_pct:.0f} % of one core -> "
              f"{'holds' if ok else 'below 45 Hz'}")
        if not ok:
            break
        best = n
        n = n + 4 if n < 16 else n + 8
    print(f"stubs holding 50 Hz within 10 %: {best}" + ("" if n <= args.max_stubs else
                                                       " (stopped at --max-stubs)"))
    return ExitCode.OK


if __name__ == "__main__":
    sys.exit(main())
