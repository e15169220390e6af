"""ODrive axes in simulation: ``candrive sim`` for a ``drive.profile: odrive`` config.

An axis per wheel, written from ODrive's own CANSimple documentation and firmware
(0.5.6's ``can_simple.cpp``, 0.6's CAN protocol page) and sharing none of candrive's
device code, so that candrive's ODrive profile is tested against an independent reading
of the protocol:

* :class:`SimAxis`: idle until Set_Axis_State asks for closed-loop control (refused
  while an error is latched: it stays idle); Set_Controller_Mode, Set_Input_Vel
  (honoured in velocity control only), Clear_Errors, Estop; an injected error disarms it
  (idle, the error latched until Clear_Errors); an optional watchdog (ODrive's
  ``axis.config.watchdog_timeout``), fed by every message to the axis;
* :class:`OdriveSimNode`: the axes on a bus with the robot's plant
  (:class:`~candrive.sim.plants.DiffPlant`): their velocities drive its wheels, its
  wheels' travel is their position; each axis sends its heartbeat every
  ``drive.heartbeat_s`` (one can be stopped) and its encoder messages at the feedback
  cycle (0.5.6: Get_Encoder_Count and Get_Encoder_Estimates, as an ODrive with
  ``encoder_count_rate_ms`` set does; 0.6: Get_Encoder_Estimates), and, when asked,
  its error messages.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import struct
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any

import can

from candrive.config import Config
from candrive.kinds import KINDS
from candrive.shell.bus import open_bus
from candrive.sim.plants import DiffPlant, DiffPlantParams

__all__ = [
    "FaultAt",
    "OdriveSimNode",
    "SimAxis",
    "error_flags",
]

log = logging.getLogger(__name__)

# command IDs (CANSimple: frame ID = node << 5 | command)
HEARTBEAT = 0x01
ESTOP = 0x02
GET_ERROR = 0x03  # 0.6 Get_Error; 0.5.6 Get_Motor_Error
SET_AXIS_STATE = 0x07
GET_ENCODER_ESTIMATES = 0x09
GET_ENCODER_COUNT = 0x0A
SET_CONTROLLER_MODE = 0x0B
SET_INPUT_VEL = 0x0D
CLEAR_ERRORS = 0x18
_HEARD = (ESTOP, SET_AXIS_STATE, SET_CONTROLLER_MODE, SET_INPUT_VEL, CLEAR_ERRORS)

IDLE = 1
CLOSED_LOOP_CONTROL = 8
VELOCITY_CONTROL = 2
POSITION_CONTROL = 3  # ODrive's default control mode

# the error flags a fault can be injected by, per firmware (ODrive's names)
_AXIS_05 = {
    "INVALID_STATE": 0x1,
    "MOTOR_FAILED": 0x40,
    "SENSORLESS_ESTIMATOR_FAILED": 0x80,
    "ENCODER_FAILED": 0x100,
    "CONTROLLER_FAILED": 0x200,
    "WATCHDOG_TIMER_EXPIRED": 0x800,
    "MIN_ENDSTOP_PRESSED": 0x1000,
    "MAX_ENDSTOP_PRESSED": 0x2000,
    "ESTOP_REQUESTED": 0x4000,
    "OVER_TEMP": 0x40000,
}
_MOTOR_05 = {  # a motor error: the axis reports MOTOR_FAILED and the motor flag
    "DRV_FAULT": 0x8,
    "CONTROL_DEADLINE_MISSED": 0x10,
    "CURRENT_LIMIT_VIOLATION": 0x1000,
    "MOTOR_THERMISTOR_OVER_TEMP": 0x20000,
    "FET_THERMISTOR_OVER_TEMP": 0x40000,
    "BRAKE_RESISTOR_DISARMED": 0x800000,
}
_AXIS_06 = {
    "INITIALIZING": 0x1,
    "SYSTEM_LEVEL": 0x2,
    "TIMING_ERROR": 0x4,
    "MISSING_ESTIMATE": 0x8,
    "BAD_CONFIG": 0x10,
    "DRV_FAULT": 0x20,
    "MISSING_INPUT": 0x40,
    "DC_BUS_OVER_VOLTAGE": 0x100,
    "DC_BUS_UNDER_VOLTAGE": 0x200,
    "DC_BUS_OVER_CURRENT": 0x400,
    "DC_BUS_OVER_REGEN_CURRENT": 0x800,
    "CURRENT_LIMIT_VIOLATION": 0x1000,
    "MOTOR_OVER_TEMP": 0x2000,
    "INVERTER_OVER_TEMP": 0x4000,
    "VELOCITY_LIMIT_VIOLATION": 0x8000,
    "POSITION_LIMIT_VIOLATION": 0x10000,
    "WATCHDOG_TIMER_EXPIRED": 0x1000000,
    "ESTOP_REQUESTED": 0x2000000,
    "SPINOUT_DETECTED": 0x4000000,
    "BRAKE_RESISTOR_DISARMED": 0x8000000,
    "THERMISTOR_DISCONNECTED": 0x10000000,
    "CALIBRATION_ERROR": 0x40000000,
}
_MOTOR_FAILED = 0x40


def error_flags(firmware: str, error: str) -> tuple[int, int]:
    """An injected error by name (ODrive's, any case, ``AXIS_ERROR_`` / ``MOTOR_ERROR_``
    prefixes allowed) or hex axis error flags (``0x1000``) → (axis error, 0.5.6 motor
    error); ValueError names what is known."""
    text = error.strip().upper()
    if text.startswith("0X"):
        flags = int(text, 16)
        if not 0 < flags < 1 << 32:
            raise ValueError(f"{error}: the axis error is 32 bits, one of them set")
        return flags, 0
    for prefix in ("AXIS_ERROR_", "MOTOR_ERROR_", "ODRIVE_ERROR_"):
        text = text.removeprefix(prefix)
    if firmware == "0.5":
        if text in _MOTOR_05:
            return _MOTOR_FAILED, _MOTOR_05[text]
        if text in _AXIS_05:
            return _AXIS_05[text], 0
        known = sorted(_AXIS_05) + sorted(_MOTOR_05)
    else:
        if text in _AXIS_06:
            return _AXIS_06[text], 0
        known = sorted(_AXIS_06)
    raise ValueError(f"{error}: not an error of firmware {firmware} ({', '.join(known)})")


@dataclass
class SimAxis:
    """One ODrive axis (see the module docstring).  Times in seconds."""

    node: int
    firmware: str  # "0.5" or "0.6"
    watchdog_s: float | None = None
    state: int = IDLE
    error: int = 0  # the axis error (0.6: active errors)
    motor_error: int = 0  # 0.5.6
    disarm_reason: int = 0  # 0.6
    control_mode: int = POSITION_CONTROL
    input_mode: int = 1
    input_vel: float = 0.0  # turns/s
    last_rx: float = -math.inf
    heartbeat_on: bool = True
    requests: list[int] = field(default_factory=list)  # the commands heard, in order

    def receive(self, cmd: int, data: bytes, t: float) -> None:
        """A frame to this axis (any of them feeds the watchdog, as on the ODrive)."""
        self.last_rx = t
        self.requests.append(cmd)
        if cmd == SET_AXIS_STATE and len(data) >= 4:
            want = struct.unpack_from("<I", data)[0]
            if want == CLOSED_LOOP_CONTROL:
                if not self.error:  # a latched error keeps it disarmed
                    self.state = CLOSED_LOOP_CONTROL
            elif want == IDLE:
                self.state = IDLE
        elif cmd == SET_CONTROLLER_MODE and len(data) >= 8:
            self.control_mode, self.input_mode = struct.unpack_from("<ii", data)
        elif cmd == SET_INPUT_VEL and len(data) >= 4:
            self.input_vel = struct.unpack_from("<f", data)[0]
        elif cmd == CLEAR_ERRORS:
            self.error = self.motor_error = self.disarm_reason = 0
        elif cmd == ESTOP:
            self.fault(_AXIS_05["ESTOP_REQUESTED"] if self.firmware == "0.5" else 0x2000000)

    def fault(self, error: int, motor_error: int = 0) -> None:
        """An error: latched, and the axis disarmed (idle)."""
        self.error |= error
        self.motor_error |= motor_error
        if self.firmware == "0.6" and not self.disarm_reason:
            self.disarm_reason = error
        self.state = IDLE

    def advance(self, t: float) -> None:
        """The watchdog, when set: closed-loop control without a message for longer
        than it is an error."""
        if (
            self.watchdog_s is not None
            and self.state == CLOSED_LOOP_CONTROL
            and t - self.last_rx > self.watchdog_s
        ):
            self.fault(0x800 if self.firmware == "0.5" else 0x1000000)

    def velocity(self) -> float:
        """The velocity the axis drives, turns/s."""
        ok = self.state == CLOSED_LOOP_CONTROL and self.control_mode == VELOCITY_CONTROL
        return self.input_vel if ok and math.isfinite(self.input_vel) else 0.0

    # ---------------------------------------------------------------- frames
    def heartbeat(self) -> bytes:
        """0.5.6: axis error, state, motor/encoder/controller error flags; 0.6: axis
        error, state, procedure result, trajectory-done flag."""
        if self.firmware == "0.5":
            tail = bytes((1 if self.motor_error else 0, 0, 0))
        else:
            tail = bytes((0, 0, 0))
        return struct.pack("<IB", self.error, self.state) + tail

    def error_message(self) -> bytes:
        """0.5.6 Get_Motor_Error (64 bits); 0.6 Get_Error (active errors, disarm reason)."""
        if self.firmware == "0.5":
            return struct.pack("<Q", self.motor_error)
        return struct.pack("<II", self.error, self.disarm_reason)


@dataclass(frozen=True, slots=True)
class FaultAt:
    """An injected event: at ``t_s`` after the start, ``wheel``'s axis gets ``error``
    (a name or hex flags), or (``error`` None) stops its heartbeat."""

    t_s: float
    wheel: str
    error: str | None


class OdriveSimNode:
    """The robot's ODrive axes on a bus (interface and channel), driving its plant."""

    def __init__(
        self,
        cfg: Config,
        params: DiffPlantParams,
        *,
        interface: str,
        channel: str,
        events: Sequence[FaultAt] = (),
        error_rate_s: float = 0.0,
        watchdog_s: float | None = None,
        truth_log: Path | None = None,
    ) -> None:
        d = cfg.drive
        self.cfg = cfg
        self.firmware = d.firmware or "0.6"
        self.plant = DiffPlant(params)
        self.params = params
        self.interface = interface
        self.channel = channel
        self.truth_log = truth_log
        self.events = sorted(events, key=lambda e: e.t_s)
        self.error_rate_s = error_rate_s
        self.unit_mps = d.velocity_unit_mps
        self.per_turn = d.velocity_unit_mps / cfg.robot.meters_per_count
        self.heartbeat_s = d.heartbeat_s
        # the wheels in side order (the plant's first wheel first), each with its axis
        # and its sign
        self.wheels = [w.name for w in sorted(KINDS[cfg.kind].facts.wheels, key=lambda w: w.side)]
        self.axes: dict[str, SimAxis] = {
            w: SimAxis(d.nodes[w], self.firmware, watchdog_s) for w in self.wheels
        }
        self.sign = {w: -1 if w in d.reversed else 1 for w in self.wheels}
        self._by_node = {a.node: a for a in self.axes.values()}
        self.sent = 0
        self.sent_by_id: dict[int, int] = {}
        self.path: list[tuple[float, float, float]] = []
        self.bus: Any = None
        self.t = 0.0

    # ---------------------------------------------------------------- control
    def inject(self, wheel: str, error: str) -> None:
        """``wheel``'s axis gets ``error`` (a name or hex flags) now."""
        flags, motor = error_flags(self.firmware, error)
        self.axes[wheel].fault(flags, motor)
        log.warning("sim: %s axis: error %s", wheel, error)

    def stop_heartbeat(self, wheel: str) -> None:
        self.axes[wheel].heartbeat_on = False
        log.warning("sim: %s axis: heartbeat stopped", wheel)

    def positions(self) -> dict[str, tuple[float, float]]:
        """Each axis' position (turns) and velocity (turns/s): its wheel's travel since
        the start (the counters start at the plant's counter start), its sign."""
        p = self.plant
        start = self.params.counter_start
        out = {}
        sides = ((p.counts_l, p.wl), (p.counts_r, p.wr))
        for w, (counts, speed) in zip(self.wheels, sides, strict=True):
            s = self.sign[w]
            out[w] = (s * (start + counts) / self.per_turn, s * speed / self.unit_mps)
        return out

    def _drive(self, t: float) -> None:
        """The axes' velocities to the plant's wheels (m/s, forward positive)."""
        v = [self.sign[w] * self.axes[w].velocity() * self.unit_mps for w in self.wheels]
        self.plant.command(t, v[0], v[1] if len(v) > 1 else None)

    def frames(self, t: float, heartbeat: bool, encoder: bool, errors: bool) -> list[can.Message]:
        out = []
        pos = self.positions() if encoder else {}
        for w in self.wheels:
            a = self.axes[w]
            base = a.node << 5
            if heartbeat and a.heartbeat_on:
                out.append((base | HEARTBEAT, a.heartbeat()))
            if encoder:
                turns, vel = pos[w]
                est = struct.pack("<ff", turns, vel)
                if self.firmware == "0.5":
                    shadow = math.floor(turns * self.per_turn)
                    wrapped = (shadow + 2**31) % 2**32 - 2**31
                    in_cpr = shadow % max(1, round(self.per_turn))
                    out.append((base | GET_ENCODER_COUNT, struct.pack("<ii", wrapped, in_cpr)))
                out.append((base | GET_ENCODER_ESTIMATES, est))
            if errors:
                out.append((base | GET_ERROR, a.error_message()))
        return [can.Message(arbitration_id=i, data=d, is_extended_id=False) for i, d in out]

    def receive(self, msg: Any, t: float) -> None:
        if msg.is_extended_id or msg.is_error_frame or msg.is_remote_frame:
            return
        node, cmd = msg.arbitration_id >> 5, msg.arbitration_id & 0x1F
        axis = self._by_node.get(node)
        if axis is not None and cmd in _HEARD:
            axis.receive(cmd, bytes(msg.data), t)

    # ---------------------------------------------------------------- run
    async def run(self, stop: asyncio.Event) -> int:
        """Run until ``stop`` is set; returns the number of encoder frames sent."""
        ids = frozenset(a.node << 5 | c for a in self.axes.values() for c in _HEARD)
        # stamped: each frame carries the time its values were sampled (open_bus)
        self.bus = open_bus(self.interface, self.channel, filter_ids=ids, stamped=True)
        t0 = time.monotonic()
        out: IO[str] | None = None
        if self.truth_log is not None:
            out = open(self.truth_log, "w", encoding="ascii")  # noqa: SIM115
            out.write("t,x,y,theta\n")
        next_hb = next_err = last_truth = 0.0
        pending = list(self.events)
        encoder_frames = 0
        try:
            while not stop.is_set():
                now = time.monotonic() - t0
                sampled = time.time()  # the frames below are the axes' state at ``now``
                self.t = now
                while pending and pending[0].t_s <= now:
                    e = pending.pop(0)
                    if e.error is None:
                        self.stop_heartbeat(e.wheel)
                    else:
                        self.inject(e.wheel, e.error)
                while (msg := self.bus.recv(timeout=0)) is not None:
                    self.receive(msg, now)
                for a in self.axes.values():
                    a.advance(now)
                self._drive(now)
                self.plant.advance(now)
                encoder = self.plant.feedback_due() is not None
                heartbeat = now >= next_hb
                if heartbeat:
                    next_hb = max(next_hb + self.heartbeat_s, now)
                errors = self.error_rate_s > 0 and now >= next_err
                if errors:
                    next_err = max(next_err + self.error_rate_s, now)
                for m in self.frames(now, heartbeat, encoder, errors):
                    m.timestamp = sampled
                    try:
                        self.bus.send(m, timeout=0)
                    except can.CanError as e:  # a full queue: this frame is lost
                        log.warning("sim: frame 0x%03X not sent: %s", m.arbitration_id, e)
                        continue
                    self.sent_by_id[m.arbitration_id] = self.sent_by_id.get(m.arbitration_id, 0) + 1
                    self.sent += 1
                encoder_frames += encoder
                if now - last_truth >= 0.02:
                    p = self.plant.pose
                    self.path.append((p.x, p.y, p.theta))
                    if out is not None:
                        out.write(f"{time.time()!r},{p.x!r},{p.y!r},{p.theta!r}\n")
                    last_truth = now
                due = min(self.plant.next_feedback_t, next_hb)
                await asyncio.sleep(max(0.0, min(due - (time.monotonic() - t0), 0.002)))
        finally:
            if out is not None:
                out.close()
            with contextlib.suppress(Exception):
                self.bus.shutdown()
        return encoder_frames


def parse_events(
    faults: Sequence[str], stops: Sequence[str], wheels: Mapping[str, int], firmware: str
) -> list[FaultAt]:
    """``--drive-fault T,WHEEL,ERROR`` and ``--drive-heartbeat-stop T,WHEEL``; ValueError
    says what is wrong."""
    out: list[FaultAt] = []
    for text, n in [(f, 3) for f in faults] + [(s, 2) for s in stops]:
        parts = [p.strip() for p in text.split(",")]
        if len(parts) != n:
            shape = "T,WHEEL,ERROR" if n == 3 else "T,WHEEL"
            raise ValueError(f"{text!r}: expected {shape}")
        try:
            t = float(parts[0])
        except ValueError:
            raise ValueError(f"{text!r}: {parts[0]!r} is not a time in seconds") from None
        if not math.isfinite(t) or t < 0:
            raise ValueError(f"{text!r}: the time must be ≥ 0 s")
        if parts[1] not in wheels:
            raise ValueError(f"{text!r}: {parts[1]!r} is no wheel ({', '.join(wheels)})")
        error = parts[2] if n == 3 else None
        if error is not None:
            try:
                error_flags(firmware, error)
            except ValueError as e:
                raise ValueError(f"{text!r}: {e}") from None
        out.append(FaultAt(t, parts[1], error))
    return out
