"""The daemon's cost: CPU per feedback frame, tick jitter, start-up time and RSS.

    .venv/bin/python bench/bench_daemon.py

* CPU µs per feedback frame through the shell and the core, against a straightforward
  python-can Notifier whose Listener decodes with cantools and integrates in Python,
  both fed the same pre-built frames, in the same run, two ways:
  - through a socket, as on socketcan: datagrams of struct can_frame with SO_TIMESTAMPNS
    (a Unix datagram pair: this kernel has no CAN), at 1 kHz, at the rate of a full
    1 Mbit/s bus, and as fast as a feeder can write.  The baseline receives as python-can's
    SocketcanBus does (select, then ``capture_message``, a wake-up per frame); the daemon
    as it does on socketcan (everything queued read just before each tick: with
    :class:`candrive.shell.recvmmsg.SocketReader`, and
    :class:`candrive.shell.recvmmsg.BatchReader`'s recvmmsg beyond 64 frames).  The
    daemon's figure is given with all its CPU, and less the CPU its ticks take anyway
    (measured with no feedback, per second);
  - from an in-memory bus without a file descriptor (the daemon's reader-thread
    fallback for the virtual bus), so the virtual bus's per-send deepcopy (~5 µs) is in
    neither.
* Tick jitter: the deviation of WHEEL_SPEED_CMD frames from their nominal period, p50
  and p99, while a feeder sends 1 kHz feedback on the virtual bus.
* Start-up time from exec to READY=1 and the RSS, for `candrive run` as a process.
"""

from __future__ import annotations

import asyncio
import logging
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

from candrive.robot import load_config
from candrive.shell.daemon import Daemon
from candrive.shell.systemd import SdNotify

CFG_PATH = _common.ROOT / "config" / "diffdrive.yaml"
N = 200_000
# How often the measuring code looks whether all frames are in: rarely, since a wake-up
# costs 0.1-0.3 ms of CPU on a VM like this one, and it is counted in the figures.
POLL_S = 0.25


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
    import candrive.shell.daemon as dmod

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
            while d.totals.received < N:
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
fd, n, gap_ns = int(sys.argv[1]), int(sys.argv[2]), int(sys.argv[3])
out, cl, cr = [], 2**31 - 100_000, 2**31 - 100_000
for k in range(n):
    cl += 40
    cr += 43
    out.append(struct.pack("=IB3xII", 0x100, 8, cl & 0xFFFFFFFF, cr & 0xFFFFFFFF))
s = socket.socket(fileno=fd)
try:
    s.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 1 << 20)
except OSError:
    pass
sys.stdin.readline()
clock = time.perf_counter_ns
nxt = clock()
for d in out:
    s.send(d)
    nxt += gap_ns  # on schedule; after a blocked send, gap_ns from now, not a burst
    if nxt < clock():
        nxt = clock() + gap_ns
    while clock() < nxt:
        pass
"""


class Feeder:
    """Another process writes the frames (as the kernel and the other nodes would) as
    struct can_frame datagrams into one end of a Unix datagram socket pair standing in
    for a raw CAN socket (this kernel has no CAN): the same datagrams, the same
    SO_TIMESTAMPNS ancillary data.  A pair's queue holds a few hundred frames, as a raw
    CAN socket's does; when it is full the feeder blocks (a CAN socket would drop), so
    no frame is lost either way.  Its CPU is not this process's.

    It writes one frame every ``gap_ns``, so kernel timestamps never repeat and every
    frame is a distinct, plausible pose update.
    """

    def __init__(self, n: int, gap_ns: int) -> None:
        self.sock, theirs = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self.proc = subprocess.Popen(
            [sys.executable, "-c", FEEDER, str(theirs.fileno()), str(n), str(gap_ns)],
            stdin=subprocess.PIPE,
            text=True,
            pass_fds=(theirs.fileno(),),
        )
        theirs.close()

    def start(self) -> None:
        assert self.proc.stdin is not None
        self.proc.stdin.write("go\n")
        self.proc.stdin.flush()

    def close(self) -> None:
        self.proc.wait(120)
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


class SocketDaemon:
    """The daemon on a :class:`SocketLikeBus`, read as on socketcan (the raw socket)."""

    def __init__(self, sock: socket.socket) -> None:
        import candrive.shell.daemon as dmod
        import candrive.shell.sources as smod

        self.dmod, self.smod = dmod, smod
        self.bus = SocketLikeBus(sock)
        self.real = dmod.open_bus, smod.raw_can_socket

    def __enter__(self) -> Daemon:
        self.dmod.open_bus = lambda *a, **k: self.bus  # type: ignore[assignment]
        self.smod.raw_can_socket = lambda bus: bus.socket  # the AF_CAN check, for the stand-in
        return Daemon(
            load_config(CFG_PATH),
            interface="socketcan",
            channel="pair",
            notifier=SdNotify({}),
            restore=False,
        )

    def __exit__(self, *exc: object) -> None:
        self.dmod.open_bus, self.smod.raw_can_socket = self.real


def idle_cpu_per_s(seconds: float = 3.0) -> float:
    """The daemon's own CPU per second with no feedback: its ticks, commands and outputs."""
    a, b = socket.socketpair(socket.AF_UNIX, socket.SOCK_DGRAM)

    async def run() -> float:
        with SocketDaemon(b) as d:
            task = asyncio.create_task(d.run())
            await asyncio.sleep(0.5)
            t0, w0 = time.process_time(), time.monotonic()
            await asyncio.sleep(seconds)
            rate = (time.process_time() - t0) / (time.monotonic() - w0)
            d.request_stop()
            await task
            return rate

    try:
        return asyncio.run(run())
    finally:
        a.close()
        b.close()


def cpu_per_frame_socket(n: int, gap_ns: int) -> tuple[float, float, float, float]:
    """Both read the same ``n`` datagrams, one every ``gap_ns``, through a socket.

    Returns the baseline's µs per frame, the daemon's (all its CPU), the daemon's less
    what it spends on its own ticks meanwhile (``idle_cpu_per_s``), and the daemon's
    mean frames per read."""
    # baseline: Notifier thread → select + capture_message → cantools → Python odometry
    feeder = Feeder(n, gap_ns)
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
        time.sleep(POLL_S)
    tb = (time.process_time() - t0) / n * 1e6
    notifier.stop()
    bus.shutdown()
    feeder.close()

    idle = idle_cpu_per_s()

    async def run() -> tuple[float, float, float]:
        feeder = Feeder(n, gap_ns)
        reads = [0]
        try:
            with SocketDaemon(feeder.sock) as d:
                real_read = d._read_pending

                def counting_read() -> int:
                    reads[0] += 1
                    return real_read()

                d._read_pending = counting_read  # type: ignore[method-assign]
                task = asyncio.create_task(d.run())
                await asyncio.sleep(0.5)
                t0, w0 = time.process_time(), time.monotonic()
                r0 = reads[0]
                feeder.start()
                while d.totals.received < n:
                    await asyncio.sleep(POLL_S)
                cpu, wall = time.process_time() - t0, time.monotonic() - w0
                nreads = reads[0] - r0
                d.request_stop()
                await task
                assert d.core is not None
                fc = d.core.snapshot(0.0).frames
                # a frame stamped in the same µs as the one before it is non_monotonic,
                # by the contract; that happens (rarely) when frames queue at 2 µs
                assert fc["feedback"] + fc["non_monotonic"] == n, {k: v for k, v in fc.items() if v}
                return cpu / n * 1e6, (cpu - idle * wall) / n * 1e6, n / max(nreads, 1)
        finally:
            feeder.close()

    td, td_marginal, per_read = asyncio.run(run())
    return tb, td, td_marginal, per_read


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


def wake_up_cost_us(hz: float = 50.0, seconds: float = 2.0) -> float:
    """The CPU one bare asyncio sleep/wake-up costs at ``hz``: what the daemon pays per
    tick whatever it does (the machine's figure, not the daemon's)."""

    async def run() -> float:
        t0, n = time.process_time(), 0
        end = time.monotonic() + seconds
        while time.monotonic() < end:
            await asyncio.sleep(1.0 / hz)
            n += 1
        return (time.process_time() - t0) / n * 1e6

    return asyncio.run(run())


def main() -> None:
    logging.disable(logging.CRITICAL)  # the daemon's own log lines (stale feedback …)
    print(
        f"this machine: one bare asyncio sleep/wake-up at 50 Hz costs {wake_up_cost_us():.0f} µs "
        "of CPU; the daemon's ticks pay it 50 times a second"
    )
    idle = idle_cpu_per_s()
    print(
        f"the daemon with no feedback (its ticks, commands and outputs): {idle * 1e3:.1f} ms CPU/s"
    )
    print(
        "CPU per feedback frame (pre-built frames; this process's CPU time, all threads; "
        "a feeder process writes the socket):"
    )
    print("  through a socket (select/epoll + recvmsg + SO_TIMESTAMPNS, as on socketcan):")
    for n, gap_us, what in (
        (20_000, 1000, "1 kHz feedback"),
        (50_000, 130, "a full 1 Mbit/s bus of 8-byte frames"),
        (200_000, 2, "as fast as the feeder writes: frames queue"),
    ):
        tb, td, tm, per_read = cpu_per_frame_socket(n, gap_us * 1000)
        print(f"   one frame every {gap_us} µs ({what}), {n} frames:")
        print(f"    baseline Notifier + capture_message + cantools + odometry: {tb:6.2f} µs")
        print(
            f"    candrive daemon (reads at the tick → shell → core):          {td:6.2f} µs"
            f"  (baseline/daemon {tb / td:.2f}); {per_read:.1f} frames per read"
        )
        print(
            f"      less its own ticks meanwhile (commands, POSE/VELOCITY/STATUS): {tm:6.2f} µs"
            f"  (baseline/daemon {tb / tm:.2f})"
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
