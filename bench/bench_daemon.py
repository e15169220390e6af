"""The daemon's cost: CPU per feedback frame, tick jitter, start-up time and RSS.

    .venv/bin/python bench/bench_daemon.py

* CPU µs per feedback frame through the shell and the core (``Daemon._handle``: the
  soft filter, bus-health, classification, odometry, controller inputs), against a
  straightforward python-can Listener that decodes with cantools and integrates in
  Python (what a Notifier would call), both fed the same pre-built frames directly, so
  the virtual bus's per-send deepcopy (~5 µs) is in neither.
* Tick jitter: the deviation of WHEEL_SPEED_CMD frames from their nominal period, p50
  and p99, while a feeder sends 1 kHz feedback on the virtual bus.
* Start-up time from exec to READY=1 and the RSS, for `candrive run` as a process.
"""

from __future__ import annotations

import asyncio
import math
import os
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
    tb, td = cpu_per_frame()
    print(
        f"CPU per feedback frame ({N:,} pre-built frames from an in-memory bus, "
        "no deepcopy; process CPU time, all threads):"
    )
    print(f"  baseline python-can Notifier + cantools + Python odometry: {tb:6.2f} µs")
    print(
        f"  candrive daemon (reader thread → loop → shell → core):      {td:6.2f} µs  "
        f"({tb / td:.2f}× the baseline's CPU)"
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
