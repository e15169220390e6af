"""The plant simulator as a node on a real bus: it plays the robot's drive electronics.

It listens for the command frames, integrates the true motion with
:class:`~candrive.plant.DiffPlant` in real time, sends the feedback frames at the DBC
cycle time and stops its wheels when commands stop (the plant's watchdog).  Optionally
it writes its true pose over time (``truth_log``: CSV ``t,x,y,theta``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from pathlib import Path
from typing import IO, Any

import can

from candrive.bus import open_bus, to_message
from candrive.codec import Codec
from candrive.config import Config
from candrive.kinematics import Pose
from candrive.plant import DiffPlant, DiffPlantParams

log = logging.getLogger(__name__)


class SimNode:
    """A differential robot on a bus (python-can interface and channel)."""

    def __init__(
        self,
        cfg: Config,
        params: DiffPlantParams,
        *,
        interface: str,
        channel: str,
        start: Pose = Pose(0.0, 0.0, 0.0),
        truth_log: Path | None = None,
    ) -> None:
        self.cfg = cfg
        self.codec = Codec(cfg)
        self.params = params
        self.plant = DiffPlant(params, pose=start)
        self.interface = interface
        self.channel = channel
        self.truth_log = truth_log
        self.sent = 0
        self.feedback_enabled = True
        self.bus: Any = None

    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set; returns the number of feedback frames sent."""
        self.bus = open_bus(self.interface, self.channel)
        t0 = time.monotonic()
        cmd_ids = set(self.codec.command_ids)
        out: IO[str] | None = None
        if self.truth_log is not None:
            out = open(self.truth_log, "w", encoding="ascii")  # noqa: SIM115
            out.write("t,x,y,theta\n")
        last_truth = -1.0
        try:
            while not stop.is_set():
                now = time.monotonic() - t0
                while True:
                    msg = self.bus.recv(timeout=0)
                    if msg is None:
                        break
                    if msg.arbitration_id in cmd_ids and not msg.is_error_frame:
                        d = self.codec.decode_command(msg.arbitration_id, bytes(msg.data))
                        if d is not None:
                            vl, vr = d.get("left_speed_cmd"), d.get("right_speed_cmd")
                            if vl is not None and vr is not None:
                                self.plant.command(now, vl, vr)
                self.plant.advance(now)
                fb = self.plant.feedback_due()
                if fb is not None and self.feedback_enabled:
                    _, (raw_l, raw_r) = fb
                    for f in self.codec.encode_counts(raw_l, raw_r):
                        try:
                            self.bus.send(to_message(f), timeout=0)
                            self.sent += 1
                        except (can.CanError, OSError) as e:
                            log.warning("feedback not sent: %s", e)
                if out is not None and now - last_truth >= 0.02:
                    p = self.plant.pose
                    out.write(f"{time.time()!r},{p.x!r},{p.y!r},{p.theta!r}\n")
                    last_truth = now
                wait = max(0.0, min(self.plant.next_feedback_t - (time.monotonic() - t0), 0.002))
                await asyncio.sleep(wait)
        finally:
            if out is not None:
                out.close()
            with contextlib.suppress(Exception):
                self.bus.shutdown()
        return self.sent
