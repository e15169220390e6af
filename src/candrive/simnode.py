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
from candrive.plant import ArticulatedPlant, ArticulatedPlantParams, DiffPlant, DiffPlantParams

log = logging.getLogger(__name__)


class SimNode:
    """A differential robot or an articulated machine on a bus (interface and channel)."""

    def __init__(
        self,
        cfg: Config,
        params: DiffPlantParams | ArticulatedPlantParams,
        *,
        interface: str,
        channel: str,
        start: Pose = Pose(0.0, 0.0, 0.0),
        truth_log: Path | None = None,
    ) -> None:
        self.cfg = cfg
        self.codec = Codec(cfg)
        self.params = params
        self.plant: DiffPlant | ArticulatedPlant = (
            ArticulatedPlant(params, pose=start)
            if isinstance(params, ArticulatedPlantParams)
            else DiffPlant(params, pose=start)
        )
        self.path: list[tuple[float, float, float]] = []  # true pose samples (x, y, θ)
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
                            self._command(now, d)
                self.plant.advance(now)
                fb = self.plant.feedback_due()
                if fb is not None and self.feedback_enabled:
                    _, values = fb
                    if isinstance(self.plant, DiffPlant):
                        frames = self.codec.encode_counts(int(values[0]), int(values[1]))
                    else:
                        frames = self.codec.encode_machine_state(values[0], values[1])
                    for f in frames:
                        try:
                            self.bus.send(to_message(f), timeout=0)
                            self.sent += 1
                        except (can.CanError, OSError) as e:
                            log.warning("feedback not sent: %s", e)
                if now - last_truth >= 0.02:
                    p = self.plant.pose
                    self.path.append((p.x, p.y, p.theta))
                    if out is not None:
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

    def _command(self, now: float, d: dict[str, float | None]) -> None:
        plant = self.plant
        if isinstance(plant, DiffPlant):
            vl, vr = d.get("left_speed_cmd"), d.get("right_speed_cmd")
            if vl is not None and vr is not None:
                plant.command(now, vl, vr)
        else:
            speed = d.get("speed_cmd")
            if speed is not None:
                plant.command(now, speed, d.get("joint_angle_cmd"))
