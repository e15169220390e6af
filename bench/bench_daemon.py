"""The daemon's cost: CPU per feedback frame, tick jitter, start-up time and RSS.

    .venv/bin/python bench/bench_daemon.py

* CPU µs per feedback frame through the shell and the core, against a straightforward
  python-can Notifier whose Listener decodes with cantools and integrates in Python,
  both fed the same pre-built frames, in the same run, two ways:
  - through a socket, as on socketcan: datagrams of struct can_frame with SO_TIMESTAMPNS
    (a Unix datagram pair: this kernel has no CAN).  The baseline receives as python-can's
    SocketcanBus does (select, then ``capture_message``); the daemon as it does on
    socketcan (``loop.add_reader`` and :class:`candrive.bus.SocketReader`);
  - from an in-memory bus without a file descriptor (the daemon's reader-thread
    fallback for the virtual bus), so the virtual bus's per-send deepcopy (~5 µs) is in
    neither.
* Tick jitter: the deviation of WHEEL_SPEED_CMD frames from their nominal period, p50
  and p99, while a feeder sends 1 kHz feedback on the virtual bus.
* Start-up time from exec to READY=1 and the RSS, for `candrive run` as a process.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import os
import select
import socket
import subprocess
import sys
import tempfile
import time
import uuid

import _common
import can
import cantools
import numpy as np
from can.interfaces.socketcan.constants import SO_TIMESTAMPNS
from can.interfaces.socketcan.socketcan import capture_message

from candrive.config import load_config
from candrive.daemon import Daemon
from candrive.systemd import SdNotify

CFG_PATH = _common.ROOT / "config" / "diffdrive.yaml"
N = 200_000


def frames() -> list[can.Message]:
    out = []
    cl = cr = 2**31 - 100_000
    t = time.time()
    for k in range(N):
        cl += 40
        cr += 43
        data = (cl & 0xFFFFFFFF).to_bytes(4, "little") + (cr & 0xFFFFFFFF).to_bytes(4, "little")
        out.append(
            can.Message(
                timestamp=t + k * 0.001, arbitration_id=0x100, is_extended_id=False, data=data
            )
        )
    return out


class Baseline(can.Listener):
    """python-can Notifier style: cantools decode + Python odometry per message."""

    def __init__(self) -> None:
        self.db = cantools.database.load_file(str(_common.ROOT / "dbc" / "diffdrive.dbc"))
        self.prev: tuple[int, int] | None = None
        self.x = self.y = self.th = 0.0

    def on_message_received(self, msg: can.Message) -> None:
        if msg.arbitration_id != 0x100:
            return
        d = self.db.decode_message(msg.arbitration_id, msg.data)
        cur = (d["LeftCount"], d["RightCount"])
        if self.prev is not None:
            nl = (cur[0] - self.prev[0] + 2**31) % 2**32 - 2**31
            nr = (cur[1] - self.prev[1] + 2**31) % 2**32 - 2**31
            dd = (nl + nr) * 1e-4 / 2
            dth = (nr - nl) * 1e-4 / 0.4
            self.x += dd * math.cos(self.th + dth / 2)
            self.y += dd * math.sin(self.th + dth / 2)
            self.th += dth
        self.prev = cur


class ListBus(can.BusABC):
    """An in-memory bus that hands out pre-built frames (no per-send deepcopy)."""

    def __init__(self, msgs: list[can.Message], **kw: object) -> None:
        super().__init__(channel="list")
        self._msgs = msgs
        self._i = 0

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        if self._i < len(self._msgs):
            m = self._msgs[self._i]
            self._i += 1
            return m, False
        time.sleep(min(timeout or 0.0, 0.01))
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    @property
    def consumed(self) -> int:
        return self._i


def cpu_per_frame() -> tuple[float, float]:
    """The in-memory path: a reader thread on a bus without a file descriptor."""
    fr = frames()
    # baseline: a python-can Notifier thread calling a cantools + Python odometry listener
    bus = ListBus(fr)
    base = Baseline()
    t0 = time.process_time()
    notifier = can.Notifier(bus, [base], timeout=0.01)
    while bus.consumed < N:
        time.sleep(0.01)
    notifier.stop()
    tb = (time.process_time() - t0) / N * 1e6
    bus.shutdown()

    cfg = load_config(CFG_PATH)
    import candrive.daemon as dmod

    async def run() -> float:
        lb = ListBus(fr)
        real = dmod.open_bus
        dmod.open_bus = lambda *a, **k: lb  # type: ignore[assignment]
        try:
            d = Daemon(
                cfg, interface="virtual", channel="list", notifier=SdNotify({}), restore=False
            )
            t0 = time.process_time()
            task = asyncio.create_task(d.run())
            while d.frames_received < N:
                await asyncio.sleep(0.01)
            t = (time.process_time() - t0) / N * 1e6
            d.request_stop()
            await task
            return t
        finally:
            dmod.open_bus = real

    td = asyncio.run(run())
    return tb, td


# ---------------------------------------------------------------- through a socket
FEEDER = r"""
import socket, struct, sys, time
path, n = sys.argv[1], int(sys.argv[2])
out, cl, cr = [], 2**31 - 100_000, 2**31 - 100_000
for k in range(n):
    cl += 40
    cr += 43
    out.append(struct.pack("=IB3xII", 0x100, 8, cl & 0xFFFFFFFF, cr & 0xFFFFFFFF))
s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
s.connect(path)
sys.stdin.readline()
gap_ns = int(sys.argv[3])
clock = time.perf_counter_ns
for d in out:
    s.send(d)
    nxt = clock() + gap_ns  # at least gap_ns apart, also after a blocked send
    while clock() < nxt:
        pass
"""


class Feeder:
    """Another process writes the frames (as the kernel and the other nodes would) as
    struct can_frame datagrams into a Unix datagram socket standing in for a raw CAN
    socket (this kernel has no CAN): the same datagrams, the same SO_TIMESTAMPNS
    ancillary data.  It blocks when the reader is behind, so frames queue as they do in
    a socket's receive buffer; its CPU is not this process's.

    It writes frames at least ``gap_ns`` apart, also after a blocked send, so kernel
    timestamps never repeat and every frame is a distinct, plausible pose update.
    """

    def __init__(self, tmp: str, n: int, gap_ns: int) -> None:
        path = os.path.join(tmp, f"can-{uuid.uuid4().hex[:8]}")
        self.sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.bind(path)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        with contextlib.suppress(OSError):  # room to queue (SO_RCVBUFFORCE needs root)
            self.sock.setsockopt(socket.SOL_SOCKET, 33, 64 << 20)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", FEEDER, path, str(n), str(gap_ns)],
            stdin=subprocess.PIPE,
            text=True,
        )

    def start(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.proc.wait(60)
        self.sock.close()


class SocketLikeBus(can.BusABC):
    """python-can's SocketcanBus receive (select, then capture_message) on any socket."""

    def __init__(self, sock: socket.socket, **kw: object) -> None:
        super().__init__(channel="pair")
        self.socket = sock

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        ready, _, _ = select.select([self.socket], [], [], timeout)
        if ready:
            return capture_message(self.socket), False
        return None, False

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        pass

    def fileno(self) -> int:
        return self.socket.fileno()


def cpu_per_frame_socket(n: int, gap_ns: int) -> tuple[float, float]:
    """Both read the same ``n`` datagrams, at least ``gap_ns`` apart, through a socket."""
    tmp = tempfile.mkdtemp(prefix="candrive-bench-")
    # baseline: Notifier thread → select + capture_message → cantools → Python odometry
    feeder = Feeder(tmp, n, gap_ns)
    bus = SocketLikeBus(feeder.sock)
    base = Baseline()
    seen = [0]

    class Counting(can.Listener):
        def on_message_received(self, msg: can.Message) -> None:
            base.on_message_received(msg)
            seen[0] += 1

    time.sleep(0.5)  # the feeder has built its frames
    t0 = time.process_time()
    notifier = can.Notifier(bus, [Counting()], timeout=0.01)
    feeder.start()
    while seen[0] < n:
        time.sleep(0.01)
    tb = (time.process_time() - t0) / n * 1e6
    notifier.stop()
    bus.shutdown()
    feeder.close()

    cfg = load_config(CFG_PATH)
    import candrive.daemon as dmod

    async def run() -> float:
        feeder = Feeder(tmp, n, gap_ns)
        sb = SocketLikeBus(feeder.sock)
        real_open, real_raw = dmod.open_bus, dmod.raw_can_socket
        dmod.open_bus = lambda *a, **k: sb  # type: ignore[assignment]
        dmod.raw_can_socket = lambda bus: bus.socket  # the AF_CAN check, for the stand-in
        try:
            d = Daemon(
                cfg, interface="socketcan", channel="pair", notifier=SdNotify({}), restore=False
            )
            task = asyncio.create_task(d.run())
            await asyncio.sleep(0.5)
            t0 = time.process_time()
            feeder.start()
            while d.frames_received < n:
                await asyncio.sleep(0.01)
            t = (time.process_time() - t0) / n * 1e6
            d.request_stop()
            await task
            assert d.core is not None
            fc = d.core.ingest.frames.as_dict()
            assert fc["feedback"] == n, {k: v for k, v in fc.items() if v}
            return t
        finally:
            dmod.open_bus, dmod.raw_can_socket = real_open, real_raw
            feeder.close()

    td = asyncio.run(run())
    return tb, td


def tick_jitter() -> tuple[float, float, int]:
    cfg = load_config(CFG_PATH)
    channel = f"bench-{uuid.uuid4().hex}"

    async def run() -> list[float]:
        d = Daemon(cfg, interface="virtual", channel=channel, notifier=SdNotify({}), restore=False)
        task = asyncio.create_task(d.run())
        feeder = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        listener = can.Bus(interface="virtual", channel=channel, ignore_config=True)
        stamps: list[float] = []
        cl = cr = 0
        t_end = time.monotonic() + 5.0
        next_fb = time.monotonic()
        while time.monotonic() < t_end:
            now = time.monotonic()
            if now >= next_fb:
                cl += 1
                cr += 1
                feeder.send(
                    can.Message(
                        arbitration_id=0x100,
                        is_extended_id=False,
                        data=cl.to_bytes(4, "little") + cr.to_bytes(4, "little"),
                    )
                )
                next_fb += 0.001
            while (m := listener.recv(timeout=0)) is not None:
                if m.arbitration_id == 0x200:
                    stamps.append(m.timestamp)
            await asyncio.sleep(0)
        d.request_stop()
        await task
        feeder.shutdown()
        listener.shutdown()
        return stamps

    stamps = asyncio.run(run())
    dev = np.abs(np.diff(np.array(stamps[10:-5])) - 0.02) * 1e3
    return float(np.percentile(dev, 50)), float(np.percentile(dev, 99)), len(stamps)


def startup() -> tuple[float, float]:
    with tempfile.TemporaryDirectory() as tmp:
        addr = os.path.join(tmp, "notify")
        s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        s.bind(addr)
        s.settimeout(20)
        env = {**os.environ, "NOTIFY_SOCKET": addr, "STATE_DIRECTORY": tmp}
        t0 = time.monotonic()
        p = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "candrive",
                "run",
                "--config",
                str(CFG_PATH),
                "--interface",
                "virtual",
                "--channel",
                "bench",
            ],
            env=env,
            stderr=subprocess.DEVNULL,
        )
        while True:
            msg = s.recv(4096).decode()
            if "READY=1" in msg:
                break
        t_ready = time.monotonic() - t0
        time.sleep(1.0)
        rss = 0.0
        with open(f"/proc/{p.pid}/status") as f:
            for line in f:
                if line.startswith("VmRSS:"):
                    rss = int(line.split()[1]) / 1024
        p.terminate()
        p.wait(10)
        s.close()
    return t_ready, rss


def main() -> None:
    print(
        "CPU per feedback frame (pre-built frames; this process's CPU time, all threads; "
        "a feeder process writes the socket):"
    )
    print("  through a socket (select/epoll + recvmsg + SO_TIMESTAMPNS, as on socketcan):")
    for n, gap_us, what in (
        (100_000, 50, "one frame per wake-up; a full 1 Mbit/s bus is ≥ 130 µs"),
        (200_000, 2, "frames queue behind each other: drained in batches"),
    ):
        tb, td = cpu_per_frame_socket(n, gap_us * 1000)
        print(f"   frames ≥ {gap_us} µs apart ({what}):")
        print(f"    baseline Notifier + capture_message + cantools + odometry: {tb:6.2f} µs")
        print(
            f"    candrive daemon (add_reader → SocketReader → shell → core): {td:6.2f} µs"
            f"  (baseline/daemon {tb / td:.2f})"
        )
    tb, td = cpu_per_frame()
    print("  from an in-memory bus (no file descriptor, no deepcopy):")
    print(f"    baseline python-can Notifier + cantools + Python odometry:           {tb:6.2f} µs")
    print(
        f"    candrive daemon (reader thread → loop → shell → core):                {td:6.2f} µs"
        f"  (baseline/daemon {tb / td:.2f})"
    )
    p50, p99, n = tick_jitter()
    print(
        f"tick jitter under 1 kHz feedback ({n} command frames in 5 s): "
        f"p50 {p50:.3f} ms, p99 {p99:.3f} ms from the 20 ms period"
    )
    t_ready, rss = startup()
    print(f"start-up: exec → READY=1 in {t_ready:.2f} s; RSS {rss:.0f} MiB")


if __name__ == "__main__":
    main()
