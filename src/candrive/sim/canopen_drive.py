"""Simulated CiA 402 wheel drives on python canopen: ``candrive sim`` for
``drive.profile: cia402`` (docs/simulation.md, "CiA 402 drives").

Each :class:`SimDrive` is one CANopen node: a ``canopen.LocalNode`` built from the
shipped EDS (:data:`EDS_PATH`), whose SDO server, NMT slave (boot-up, heartbeat
producer), EMCY producer and PDO maps carry the drive's traffic, and whose object
dictionary callbacks hold the drive itself.  It is an independent stack on purpose: the
master candrive runs is tested against python canopen's slave side, never against code
it shares.

Theory of operation.  A :class:`DriveBus` owns one python-can bus, one
``canopen.Network`` and one loop; nothing runs on python canopen's notifier thread, so
a drive's state changes only inside :meth:`DriveBus.poll` (the heartbeat producers are
the bus's own periodic senders).  Each poll, in this order:

1. every drive's :meth:`SimDrive.update` runs its clocks (boot, the heartbeat consumer,
   injected faults) and its velocity profile, giving a demand in the drive's velocity
   unit per second;
2. the wheels (:class:`IdealWheels`, or the robot's plant) turn the demands into
   velocity actual and position actual, read back by :meth:`SimDrive.measured`;
3. the frames received meanwhile are dispatched: NMT, SDO requests, RPDOs, SYNC, the
   master's heartbeat;
4. each drive sends its TPDOs that are due (event timer, a statusword change).

The CiA 402 state machine is one table, :data:`TRANSITIONS`: (state, command) → (next
state, the standard's transition number); the controlword is decoded by
:func:`decode_controlword` and states are read back from a statusword with the standard
masks (:func:`state_of`).  Choices where the standard leaves room, and what python
canopen's ``LocalNode`` could not do alone, are listed in docs/simulation.md.
"""

from __future__ import annotations

import contextlib
import enum
import logging
import math
import queue
import struct
import threading
import time
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import can
import canopen
from canopen import SdoAbortedError

from candrive.sim.canopen_comm import DriveComm
from candrive.sim.canopen_pdo import NMT_OPERATIONAL, od_get, od_store
from candrive.throttle import LogThrottle

__all__ = [
    "ABORT_CODES",
    "EDS_PATH",
    "EMCY_HEARTBEAT",
    "EMCY_STO",
    "TRANSITIONS",
    "Command",
    "DriveBus",
    "DriveSpec",
    "DriveWarning",
    "Fault",
    "Hang",
    "HeartbeatStop",
    "IdealWheels",
    "Injection",
    "PowerLoss",
    "SafeTorqueOff",
    "Scheduled",
    "SimDrive",
    "State",
    "Wheels",
    "decode_controlword",
    "error_register",
    "state_of",
    "transition",
]

log = logging.getLogger(__name__)

EDS_PATH = Path(__file__).resolve().parent.parent / "data" / "eds" / "cia402-wheel.eds"

EMCY_HEARTBEAT = 0x8130  # CiA 301: life guard error or heartbeat error
EMCY_STO = 0x5441  # CiA 402 device hardware, contacts: the safe-torque-off input

# CiA 301's SDO abort codes that the drive sends (with their meaning, for logs and tests)
ABORT_CODES: Mapping[int, str] = {
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write-only object",
    0x06010002: "attempt to write a read-only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "the number and length of the objects to be mapped would exceed the PDO length",
    0x06040043: "general parameter incompatibility",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x06090031: "value of parameter written too high",
    0x06090032: "value of parameter written too low",
    0x08000000: "general error",
    0x08000022: "data cannot be transferred or stored because of the present device state",
}

_MODE_VL, _MODE_PV, _MODE_CSV = 2, 3, 9


# ---------------------------------------------------------------- the CiA 402 tables


class State(enum.Enum):
    """The drive states of CiA 402, each as (statusword mask, bits under the mask)."""

    NOT_READY_TO_SWITCH_ON = (0x4F, 0x00)
    SWITCH_ON_DISABLED = (0x4F, 0x40)
    READY_TO_SWITCH_ON = (0x6F, 0x21)
    SWITCHED_ON = (0x6F, 0x23)
    OPERATION_ENABLED = (0x6F, 0x27)
    QUICK_STOP_ACTIVE = (0x6F, 0x07)
    FAULT_REACTION_ACTIVE = (0x4F, 0x0F)
    FAULT = (0x4F, 0x08)

    @property
    def label(self) -> str:
        """The state's name as the standard (and python canopen's ``State402``) spell it."""
        return self.name.replace("_", " ")


# the power stage is on (statusword bit 4, voltage enabled) in these states
_VOLTAGE = frozenset(
    {
        State.READY_TO_SWITCH_ON,
        State.SWITCHED_ON,
        State.OPERATION_ENABLED,
        State.QUICK_STOP_ACTIVE,
        State.FAULT_REACTION_ACTIVE,
    }
)


class Command(enum.Enum):
    """The device control commands a controlword carries (CiA 402, "Controlword")."""

    SHUTDOWN = "shutdown"  # 0xxx x110
    SWITCH_ON = "switch on"  # 0xxx 0111; from Operation enabled: disable operation
    ENABLE_OPERATION = "enable operation"  # 0xxx 1111
    DISABLE_VOLTAGE = "disable voltage"  # 0xxx xx0x
    QUICK_STOP = "quick stop"  # 0xxx x01x
    FAULT_RESET = "fault reset"  # bit 7 rising


# (state, command) -> (next state, the transition's number in CiA 402's state diagram).
# Not here, because no command makes them: 0 and 1 (power on: Not ready to switch on,
# then Switch on disabled by itself), 12 after a quick stop with option 0-4 once the
# wheel stands, 13 (a fault, from any state) and 14 (the fault reaction done).
TRANSITIONS: Mapping[tuple[State, Command], tuple[State, int]] = {
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 2),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON): (State.SWITCHED_ON, 3),
    # "switch on + enable operation" from Ready to switch on: 3, then 4 at once
    (State.READY_TO_SWITCH_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 4),
    (State.OPERATION_ENABLED, Command.SWITCH_ON): (State.SWITCHED_ON, 5),
    (State.SWITCHED_ON, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 6),
    (State.READY_TO_SWITCH_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 7),
    (State.READY_TO_SWITCH_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 7),
    (State.OPERATION_ENABLED, Command.SHUTDOWN): (State.READY_TO_SWITCH_ON, 8),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 9),
    (State.SWITCHED_ON, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 10),
    (State.SWITCHED_ON, Command.QUICK_STOP): (State.SWITCH_ON_DISABLED, 10),
    (State.OPERATION_ENABLED, Command.QUICK_STOP): (State.QUICK_STOP_ACTIVE, 11),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE): (State.SWITCH_ON_DISABLED, 12),
    (State.FAULT, Command.FAULT_RESET): (State.SWITCH_ON_DISABLED, 15),
    # only with quick stop option 5-8 (stay in Quick stop active): see transition()
    (State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION): (State.OPERATION_ENABLED, 16),
}


def decode_controlword(controlword: int, previous: int) -> Command | None:
    """The command a controlword gives, ``previous`` being the one before it (the fault
    reset is bit 7's rising edge; while bit 7 stays set, no command is given)."""
    if controlword & 0x80:
        return None if previous & 0x80 else Command.FAULT_RESET
    if not controlword & 0x02:
        return Command.DISABLE_VOLTAGE
    if not controlword & 0x04:
        return Command.QUICK_STOP
    if not controlword & 0x01:
        return Command.SHUTDOWN
    return Command.ENABLE_OPERATION if controlword & 0x08 else Command.SWITCH_ON


def transition(state: State, command: Command, quick_stop_option: int) -> tuple[State, int] | None:
    """Where ``command`` takes a drive in ``state`` (and the transition's number), or
    None when the command does nothing there."""
    if (state, command) == (State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION) and not (
        5 <= quick_stop_option <= 8
    ):
        return None
    return TRANSITIONS.get((state, command))


def state_of(statusword: int) -> State | None:
    """The state a statusword shows (the standard masks), or None for none of them."""
    for s in State:
        mask, bits = s.value
        if statusword & mask == bits:
            return s
    return None


def error_register(code: int) -> int:
    """The error register (0x1001) bits CiA 301 gives an EMCY error code: bit 0 (generic)
    always, bit 1 current (0x2xxx), 2 voltage (0x3xxx), 3 temperature (0x4xxx),
    4 communication (0x81xx), 7 manufacturer specific (0xFFxx)."""
    reg = 0x01
    if code & 0xF000 == 0x2000:
        reg |= 0x02
    elif code & 0xF000 == 0x3000:
        reg |= 0x04
    elif code & 0xF000 == 0x4000:
        reg |= 0x08
    elif code & 0xFF00 == 0x8100:
        reg |= 0x10
    elif code & 0xFF00 == 0xFF00:
        reg |= 0x80
    return reg


def _ramp(v: float, target: float, dt: float, accel: float, decel: float) -> float:
    """The velocity demand after ``dt`` moving from ``v`` toward ``target``: speeding up
    at ``accel``, slowing down at ``decel`` (through zero: down to 0, then up)."""
    while dt > 0.0 and v != target:
        if v != 0.0 and (target == 0.0 or (target > 0) != (v > 0) or abs(target) < abs(v)):
            goal = target if target != 0.0 and (target > 0) == (v > 0) else 0.0
            step = decel * dt
            if abs(v - goal) > step:
                return v - math.copysign(step, v)
            dt -= abs(v - goal) / decel
            v = goal
        else:
            step = accel * dt
            return target if abs(target - v) <= step else v + math.copysign(step, target)
    return v


def _target(mode: int, get: Callable[[int], int], csv_target: int) -> int:
    """The velocity target of ``mode`` (0x60FF, csv's as of the last SYNC, 0x6042)."""
    if mode == _MODE_PV:
        return get(0x60FF)
    if mode == _MODE_CSV:
        return csv_target
    if mode == _MODE_VL:
        return get(0x6042)
    return 0


def _next_demand(
    state: State, v: float, dt: float, cw: int, mode: int, hung: bool, csv_target: int,
    get: Callable[[int], int],
) -> float:  # fmt: skip
    """The profile's velocity demand after ``dt`` from ``v``, by the drive's state and
    mode, its controlword ``cw`` and its objects (``get``: 0x6083-0x6085 accelerations,
    0x605A quick stop option, the targets)."""
    decel = float(get(0x6084))
    quick = float(get(0x6085))
    if hung or state is State.FAULT_REACTION_ACTIVE:
        return _ramp(v, 0.0, dt, quick, quick)
    if state is State.QUICK_STOP_ACTIVE:
        option = get(0x605A)
        if option == 0:
            return 0.0  # disable the drive function: the wheel coasts
        rate = decel if option in (1, 5) else quick
        return _ramp(v, 0.0, dt, rate, rate)
    if state is not State.OPERATION_ENABLED:
        return 0.0  # the power stage is off
    accel = float(get(0x6083))
    if cw & 0x0100:  # halt
        return _ramp(v, 0.0, dt, decel, decel)
    if mode == _MODE_CSV:
        return float(csv_target)  # the master interpolates
    if mode == _MODE_VL:
        if not cw & 0x0010:  # ramp function disabled: stop at once
            return _ramp(v, 0.0, dt, quick, quick)
        if not cw & 0x0020:  # ramp locked: hold the demand
            return v
        return _ramp(v, float(get(0x6042)) if cw & 0x0040 else 0.0, dt, accel, decel)
    if mode == _MODE_PV:
        return _ramp(v, float(get(0x60FF)), dt, accel, decel)
    return _ramp(v, 0.0, dt, decel, decel)


def _error_register(fault: int, sto: bool, warning: int | None, comm_error: bool) -> int:
    """0x1001 from the errors present: the fault's code, the safe-torque-off, a
    warning's code, a lost heartbeat (:func:`error_register` of each)."""
    reg = error_register(warning) if warning is not None else 0
    for code in (fault, EMCY_STO if sto else 0, EMCY_HEARTBEAT if comm_error else 0):
        if code:
            reg |= error_register(code)
    return reg


# ---------------------------------------------------------------- what goes wrong


@dataclass(frozen=True, slots=True)
class Fault:
    """A drive fault: Fault reaction active (stopping on the quick stop deceleration),
    then Fault; an EMCY with ``code`` and its error register.  A fault reset clears it."""

    code: int

    def __str__(self) -> str:
        return f"Fault(code=0x{self.code:04X})"


@dataclass(frozen=True, slots=True)
class PowerLoss:
    """The drive loses power for ``seconds``: silence, then a boot-up with its defaults."""

    seconds: float


@dataclass(frozen=True, slots=True)
class SafeTorqueOff:
    """The safe-torque-off input drops: the drive falls to Switch on disabled (EMCY
    :data:`EMCY_STO`) and refuses Shutdown until the input returns (after ``seconds``;
    None: never)."""

    seconds: float | None = None


@dataclass(frozen=True, slots=True)
class HeartbeatStop:
    """The heartbeat producer stops; the drive otherwise works on (its PDOs, SDO)."""


@dataclass(frozen=True, slots=True)
class Hang:
    """The drive's communication hangs: no heartbeat, no PDO, no SDO answer, frames
    ignored; its power stage stops the wheel on the quick stop deceleration.  Only a
    power loss ends it."""


@dataclass(frozen=True, slots=True)
class DriveWarning:
    """A warning: an EMCY with ``code`` and statusword bit 7 for ``seconds``, then the
    EMCY error reset (code 0)."""

    code: int
    seconds: float = 1.0

    def __str__(self) -> str:
        return f"DriveWarning(code=0x{self.code:04X}, seconds={self.seconds:g})"


Injection = Fault | PowerLoss | SafeTorqueOff | HeartbeatStop | Hang | DriveWarning


@dataclass(frozen=True, slots=True)
class Scheduled:
    """An injection at ``t_s`` seconds after the drives started, into ``wheel``'s drive."""

    t_s: float
    wheel: str
    what: Injection


@dataclass(frozen=True, slots=True)
class DriveSpec:
    """One wheel's drive: its node, and how it differs from a healthy one."""

    wheel: str
    node_id: int
    eds: Path = EDS_PATH
    # parameters the drive keeps in its own memory and has again after every boot (the
    # vendor's commissioning): {(index, sub-index): value}, e.g. the profile ramps
    stored: Mapping[tuple[int, int], int] = field(default_factory=dict)
    counter_start: int = 0  # position actual at boot, counts
    keep_position: bool = False  # position actual survives a boot (an absolute encoder)
    init_s: float = 0.05  # time in Not ready to switch on after a boot
    silent: bool = False  # never answers, never sends (a node that is not there)
    start_fault: int | None = None  # boots into Fault with this EMCY code
    start_quick_stop: bool = False  # boots into Quick stop active (and stays there)
    # SDO requests for these objects are aborted: {(index, sub-index or None): code}
    aborts: Mapping[tuple[int, int | None], int] = field(default_factory=dict)


# ---------------------------------------------------------------- the wheels


class Wheels(Protocol):
    """What turns the drives' demands into motion (velocity and position actual)."""

    def advance(self, now: float, demands: Mapping[str, float]) -> None:
        """Move to ``now``; ``demands`` (per wheel, the drive's velocity units/s, its
        own sign) hold from now on."""
        ...

    def velocity(self, wheel: str) -> float:
        """The wheel's velocity actual, the drive's units/s and sign."""
        ...

    def position(self, wheel: str) -> float:
        """The wheel's position since the start, counts, the drive's sign."""
        ...


class IdealWheels:
    """Wheels that follow the demand exactly, each on its own (a drive on a test bench)."""

    def __init__(self, wheels: Sequence[str], *, counts_per_unit: float = 1.0) -> None:
        self._v = dict.fromkeys(wheels, 0.0)
        self._pos = dict.fromkeys(wheels, 0.0)
        self._t: float | None = None
        self.counts_per_unit = counts_per_unit  # encoder counts per velocity unit·s

    def advance(self, now: float, demands: Mapping[str, float]) -> None:
        if self._t is not None:
            dt = now - self._t
            for w, v in self._v.items():
                self._pos[w] += v * dt * self.counts_per_unit
        self._t = now
        self._v.update(demands)

    def velocity(self, wheel: str) -> float:
        return self._v[wheel]

    def position(self, wheel: str) -> float:
        return self._pos[wheel]


# ---------------------------------------------------------------- one drive


class SimDrive:
    """One simulated CiA 402 drive: a ``canopen.LocalNode`` on ``network``.

    Its OD callbacks hold the drive: the statusword, the modes, velocity and position
    actual are read from it, the controlword, targets and PDO parameters written to it
    (and checked as CiA 301 asks).  Driven by :class:`DriveBus`; not thread-safe.
    """

    def __init__(self, spec: DriveSpec, network: canopen.Network) -> None:
        self.spec = spec
        self.wheel = spec.wheel
        self.network = network
        self.comm = DriveComm(self, network)  # its CANopen side
        self.node = self.comm.node
        self.state = State.NOT_READY_TO_SWITCH_ON
        # (t, state, transition number) and (t, code, error register) of the EMCYs sent,
        # the latest of each
        self.transitions: deque[tuple[float, State, int | None]] = deque(maxlen=10_000)
        self.emcys: deque[tuple[float, int, int]] = deque(maxlen=10_000)
        self.powered = False
        self.hung = False
        self.heartbeat_stopped = False
        self.demand = 0.0  # velocity demand, the drive's units/s
        self.velocity_actual = 0.0
        self.position_actual = spec.counter_start
        self.now = 0.0
        self._t_last: float | None = None
        self._pos_offset = 0.0
        self._pos_raw = 0.0
        self._controlword = 0
        self._csv_target = 0
        self._fault_code = 0  # the fault's error code (0x603F), 0: none
        self._sto_active = False
        self._sto_until: float | None = None
        self._warning: tuple[int, float] | None = None  # (code, until)
        self._comm_error = False
        self._init_until: float | None = None
        self._power_on_at: float | None = None

    # ------------------------------------------------------------ what the bus calls

    def start(self, now: float) -> None:
        """Power on (unless the node is silent)."""
        self.now = now
        if not self.spec.silent:
            self.boot(now)

    def apply(self, what: Injection, now: float) -> None:
        """Inject ``what`` now."""
        self.now = now
        if isinstance(what, PowerLoss):
            self._power_off(now)
            self._power_on_at = now + what.seconds
            return
        if not self.powered:
            return
        if isinstance(what, Fault):
            self._fault(what.code, now)
        elif isinstance(what, SafeTorqueOff):
            self._sto_active = True
            self._sto_until = None if what.seconds is None else now + what.seconds
            self.emcy(EMCY_STO, now)
            if self.state in _VOLTAGE and self.state is not State.FAULT_REACTION_ACTIVE:
                self._enter(State.SWITCH_ON_DISABLED, None, now)
        elif isinstance(what, HeartbeatStop):
            self.heartbeat_stopped = True
            self.node.nmt.stop_heartbeat()
        elif isinstance(what, Hang):
            self.hung = True
            self.node.nmt.stop_heartbeat()
        elif isinstance(what, DriveWarning):
            self._warning = (what.code, now + what.seconds)
            self.emcy(what.code, now)

    def update(self, now: float) -> None:
        """Run the drive's clocks and its velocity profile up to ``now``."""
        self.now = now
        dt = 0.0 if self._t_last is None else max(0.0, now - self._t_last)
        self._t_last = now
        if not self.powered:
            self.demand = 0.0
            if self._power_on_at is not None and now >= self._power_on_at:
                self._power_on_at = None
                self.boot(now)
            return
        if self._init_until is not None and now >= self._init_until:
            self._init_until = None
            self._initialised(now)
        if self._sto_until is not None and now >= self._sto_until:
            self._sto_active = False
            self._sto_until = None
            self._error_gone(now)
        if self._warning is not None and now >= self._warning[1]:
            self._warning = None
            self._error_gone(now)
        self.demand = _next_demand(
            self.state, self.demand, dt, self._controlword, self.mode, self.hung,
            self._csv_target, self._get,
        )  # fmt: skip
        if self._stopped():
            if self.state is State.FAULT_REACTION_ACTIVE:
                self._enter(State.FAULT, 14, now)
            elif self.state is State.QUICK_STOP_ACTIVE and self._quick_stop_option() <= 4:
                self._enter(State.SWITCH_ON_DISABLED, 12, now)

    def measured(self, velocity: float, position: float) -> None:
        """The wheel's velocity (units/s) and position (counts) as the encoder reads them."""
        self.velocity_actual = velocity
        self._pos_raw = position
        self.position_actual = _wrap32(
            self.spec.counter_start + math.floor(position - self._pos_offset)
        )

    def transmit_due(self, now: float) -> None:
        """Send the event-driven TPDOs that are due (event timer, statusword change)."""
        self.comm.pdos.transmit_due(now)

    def next_deadline(self) -> float:
        """When the drive next has something to do by itself (absent any frame)."""
        times = [math.inf]
        if not self.powered:
            times.append(self._power_on_at if self._power_on_at is not None else math.inf)
            return min(times)
        for t in (self._init_until, self._sto_until):
            if t is not None:
                times.append(t)
        if self._warning is not None:
            times.append(self._warning[1])
        comm = self.comm
        if comm.consumer_last is not None:
            times.append(comm.consumer_last + comm.consumer_time_s)
        if self.node.nmt.state == NMT_OPERATIONAL:
            times += comm.pdos.next_due()
        if self.demand != 0.0 or self.velocity_actual != 0.0:
            times.append(self.now + 0.005)  # the profile and the wheel are moving
        return min(times)

    def shutdown(self) -> None:
        """Stop the heartbeat producer (the bus's periodic sender)."""
        with contextlib.suppress(can.CanError, OSError):
            self.node.nmt.stop_heartbeat()

    def bus_replaced(self) -> None:
        """The network has a new bus: the heartbeat producer starts again on it."""
        ms = self._get(0x1017)
        if self.talks() and not self.heartbeat_stopped and ms:
            self.node.nmt.start_heartbeat(ms)

    # ------------------------------------------------------------ what can be read

    @property
    def statusword(self) -> int:
        """The statusword (0x6041) as the drive reports it now."""
        if not self.powered:
            return 0
        _, bits = self.state.value
        sw = bits | 0x0200  # bit 9 remote: the controlword is obeyed
        if self.state in _VOLTAGE:
            sw |= 0x0010
        if self._warning is not None:
            sw |= 0x0080
        mode = self.mode
        standing = abs(self.velocity_actual) <= self._get(0x606F)
        if self.state is State.OPERATION_ENABLED:
            halted = self._controlword & 0x0100
            target = 0.0 if halted else float(_target(mode, self._get, self._csv_target))
            if abs(target - self.velocity_actual) <= self._get(0x606D):
                sw |= 0x0400  # target reached
            if mode == _MODE_PV and standing:
                sw |= 0x1000  # pv: speed = 0
            elif mode == _MODE_CSV:
                sw |= 0x1000  # csv: the drive follows the target
        elif self.state is State.QUICK_STOP_ACTIVE and self.demand == 0.0 and standing:
            sw |= 0x0400
        return sw

    @property
    def mode(self) -> int:
        """The mode of operation in force (0x6061)."""
        return self._get(0x6060)

    @property
    def error_code(self) -> int:
        """0x603F: the code of the fault (or the safe-torque-off), 0 for none."""
        if self._fault_code:
            return self._fault_code
        return EMCY_STO if self._sto_active else 0

    @property
    def nmt_state(self) -> str:
        """The NMT state (python canopen's names), ``OFF`` while unpowered."""
        return str(self.node.nmt.state) if self.powered else "OFF"

    # ------------------------------------------------------------ boot and power

    def boot(self, now: float) -> None:
        """Power-on or reset node: defaults (and the stored parameters), Not ready to
        switch on, the boot-up message, pre-operational."""
        self.comm.reset_values(range(0x0000, 0x10000))
        self.powered = True
        self.hung = False
        self.heartbeat_stopped = False
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.transitions.append((now, self.state, 0))
        self._controlword = 0
        self._csv_target = 0
        self.demand = 0.0
        self._fault_code = 0
        self._sto_active = False
        self._sto_until = None
        self._warning = None
        self._init_until = now + self.spec.init_s
        if not self.spec.keep_position:
            self._pos_offset = self._pos_raw
            self.measured(self.velocity_actual, self._pos_raw)
        self.comm.restart()

    def _power_off(self, now: float) -> None:
        self.now = now
        self.node.nmt.stop_heartbeat()
        self.powered = False
        self.demand = 0.0
        self._init_until = None
        self.comm.consumer_last = None
        log.info("node %d (%s): power lost", self.spec.node_id, self.wheel)

    def _initialised(self, now: float) -> None:
        """The end of a boot's initialisation (transition 1, or the start condition)."""
        if self.spec.start_fault is not None:
            self._fault_code = self.spec.start_fault
            self._enter(State.FAULT, 13, now)
            self.emcy(self.spec.start_fault, now)
        elif self.spec.start_quick_stop:
            self._store(0x605A, 0, 6)  # stay in Quick stop active
            self._enter(State.QUICK_STOP_ACTIVE, 11, now)
        else:
            self._enter(State.SWITCH_ON_DISABLED, 1, now)

    def talks(self) -> bool:
        return self.powered and not self.hung

    # ------------------------------------------------------------ the state machine

    def _enter(self, state: State, number: int | None, now: float) -> None:
        if state is self.state:
            return
        was, nid = self.state.label, self.spec.node_id
        log.debug("node %d (%s): %s -> %s (%s)", nid, self.wheel, was, state.label, number)
        self.state = state
        self.transitions.append((now, state, number))

    def command(self, controlword: int) -> None:
        command = decode_controlword(controlword, self._controlword)
        self._controlword = controlword
        if command is None:
            return
        if command is Command.SHUTDOWN and self._sto_active:
            return  # no power stage while the safe-torque-off input is low
        to = transition(self.state, command, self._quick_stop_option())
        if to is None:
            return
        state, number = to
        if command is Command.FAULT_RESET:
            self._fault_code = 0
            self._error_gone(self.now)
        self._enter(state, number, self.now)

    def _fault(self, code: int, now: float) -> None:
        if self.state in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            return
        self._fault_code = code
        log.info("node %d (%s): fault 0x%04X", self.spec.node_id, self.wheel, code)
        self.emcy(code, now)
        self._enter(State.FAULT_REACTION_ACTIVE, 13, now)

    def _quick_stop_option(self) -> int:
        return self._get(0x605A)

    def _stopped(self) -> bool:
        return self.demand == 0.0 and abs(self.velocity_actual) <= self._get(0x606F)

    # ------------------------------------------------------------ errors and EMCY

    def emcy(self, code: int, now: float) -> None:
        reg = self.error_register_now() | (error_register(code) if code else 0)
        if self.talks():
            self.emcys.append((now, code, reg))
            self.node.emcy.send(code, reg)

    def error_register_now(self) -> int:
        """0x1001 now."""
        warning = None if self._warning is None else self._warning[0]
        return _error_register(self._fault_code, self._sto_active, warning, self._comm_error)

    def _error_gone(self, now: float) -> None:
        """An error went away: the EMCY error reset once nothing is left."""
        if self.error_register_now() == 0:
            self.emcy(0x0000, now)

    # ------------------------------------------------------------ the heartbeat consumer

    def comm_restored(self) -> None:
        """The master's heartbeat heard: a communication error it caused is gone."""
        if self._comm_error:
            self._comm_error = False
            self._error_gone(self.now)

    def comm_reset(self) -> None:
        """A boot's, or a reset communication's, restart of communication."""
        self._comm_error = False

    def synced(self) -> None:
        """A SYNC, its RPDOs applied: csv's target takes effect."""
        self._csv_target = self._get(0x60FF)

    def watch_master(self, now: float) -> None:
        """The consumer heartbeat: candrive's heartbeat is late, react per 0x6007.  Run
        after the round's frames are dispatched, so a simulator that was itself starved
        judges by the heartbeats that had arrived by ``now``, not by its own lateness."""
        if not self.powered or self.hung or not self.comm.consumer_late(now):
            return
        self._comm_error = True
        producer = self.comm.consumer_node
        log.info("node %d (%s): heartbeat of node %d lost", self.spec.node_id, self.wheel, producer)
        option = self._get(0x6007)
        if option == 1:
            self._comm_error = False  # the fault carries it from here
            self._fault(EMCY_HEARTBEAT, now)
            return
        self.emcy(EMCY_HEARTBEAT, now)
        command = {2: Command.DISABLE_VOLTAGE, 3: Command.QUICK_STOP}.get(option)
        if command is not None:
            to = transition(self.state, command, self._quick_stop_option())
            if to is not None:
                self._enter(*to, now)

    # ------------------------------------------------------------ frames in

    # ------------------------------------------------------------ the object dictionary

    # ------------------------------------------------------------ helpers

    def _get(self, index: int, sub: int = 0) -> int:
        """An object's current value (read as python canopen's SDO server reads it)."""
        return od_get(self.node, index, sub)

    def _store(self, index: int, sub: int, value: int) -> None:
        od_store(self.node, index, sub, value)


def _wrap32(v: int) -> int:
    v &= 0xFFFFFFFF
    return v - (1 << 32) if v >= 1 << 31 else v


def _clamp(v: int, bits: int) -> int:
    hi = (1 << (bits - 1)) - 1
    return max(-hi - 1, min(hi, v))


# ---------------------------------------------------------------- the bus


class _Network(canopen.Network):
    """python canopen's network, counting what it sends, and never raising on a send a
    full transmit queue refused (the frame is lost, as on a real drive)."""

    def __init__(self, bus: Any) -> None:
        super().__init__(bus)
        self.sent_by_id: dict[int, int] = {}
        self.send_errors = 0
        self._throttle = LogThrottle(log)

    def send_message(self, can_id: int, data: bytes, remote: bool = False) -> None:
        try:
            if self.bus is None:
                raise can.CanOperationError("the bus is down")
            super().send_message(can_id, data, remote)
        except (can.CanError, OSError) as e:
            self.send_errors += 1
            self._throttle.at(
                time.monotonic(),
                "send",
                logging.WARNING,
                "drive frame 0x%03X not sent: %s",
                can_id,
                e,
            )
            return
        self.sent_by_id[can_id] = self.sent_by_id.get(can_id, 0) + 1


class DriveBus:
    """Simulated drives on one python-can bus: one ``canopen.Network``, one loop.

    ``specs`` are the drives, ``wheels`` what they turn (default :class:`IdealWheels`),
    ``schedule`` the injections by time.  Call :meth:`start`, then :meth:`poll` in a loop
    (or :meth:`run`, or :meth:`running` for a background thread).
    """

    def __init__(
        self,
        bus: Any,
        specs: Sequence[DriveSpec],
        *,
        wheels: Wheels | None = None,
        schedule: Sequence[Scheduled] = (),
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        names = [s.wheel for s in specs]
        if len(set(names)) != len(names) or len({s.node_id for s in specs}) != len(specs):
            raise ValueError("each drive needs its own wheel and node ID")
        self.bus = bus
        self.network = _Network(bus)
        self.drives = {s.wheel: SimDrive(s, self.network) for s in specs}
        self.wheels: Wheels = wheels if wheels is not None else IdealWheels(names)
        unknown = sorted({s.wheel for s in schedule} - set(names))
        if unknown:
            raise ValueError(f"no drive for wheel {unknown[0]!r}")
        self._schedule = sorted(schedule, key=lambda s: s.t_s)
        self._clock = clock
        self._calls: queue.SimpleQueue[Callable[[float], None]] = queue.SimpleQueue()
        self.t0: float | None = None
        self.dispatch_errors = 0

    @property
    def sent_by_id(self) -> Mapping[int, int]:
        """Frames the drives sent, per COB-ID (the heartbeats, sent by the bus's periodic
        senders, are not counted)."""
        return self.network.sent_by_id

    def start(self) -> None:
        """Power the drives on (boot-up messages)."""
        now = self._clock()
        self.t0 = now
        for d in self.drives.values():
            d.start(now)
        self._advance(now)

    def inject(self, wheel: str, what: Injection) -> None:
        """Inject ``what`` into ``wheel``'s drive at the next poll (from any thread)."""
        drive = self.drives[wheel]
        self._calls.put(lambda now: drive.apply(what, now))

    def call(self, fn: Callable[[float], None]) -> None:
        """Run ``fn(now)`` in the loop at the next poll (from any thread)."""
        self._calls.put(fn)

    def poll(self, max_wait_s: float = 0.05) -> None:
        """Wait for a frame or the next deadline (at most ``max_wait_s``), then run one
        round: clocks and wheels, the frames received, the TPDOs due."""
        if self.t0 is None:
            self.start()
        now = self._clock()
        wait = min(max_wait_s, self.next_deadline() - now)
        msg = self.bus.recv(timeout=max(0.0, wait))
        now = self._clock()
        while True:
            try:
                fn = self._calls.get_nowait()
            except queue.Empty:
                break
            fn(now)
        self._run_schedule(now)
        self._advance(now)
        while msg is not None:
            self._dispatch(msg)
            msg = self.bus.recv(timeout=0.0)
        for d in self.drives.values():
            d.watch_master(now)
            d.transmit_due(now)

    def next_deadline(self) -> float:
        t = min(d.next_deadline() for d in self.drives.values())
        if self._schedule and self.t0 is not None:
            t = min(t, self.t0 + self._schedule[0].t_s)
        return t

    def run(self, stop: threading.Event, max_wait_s: float = 0.05) -> None:
        """Poll until ``stop`` is set, then stop the heartbeats."""
        try:
            while not stop.is_set():
                self.poll(max_wait_s)
        finally:
            self.close()

    @contextlib.contextmanager
    def running(self) -> Iterator[DriveBus]:
        """The loop in a background thread for the ``with`` block (tests, benches)."""
        stop = threading.Event()
        self.start()
        errors: list[BaseException] = []

        def loop() -> None:
            try:
                self.run(stop, 0.01)
            except BaseException as e:  # re-raised in the caller's thread
                errors.append(e)

        th = threading.Thread(target=loop, name="sim-drives", daemon=True)
        th.start()
        try:
            yield self
        finally:
            stop.set()
            th.join(timeout=10)
        if errors:
            raise errors[0]

    def close(self) -> None:
        """Stop the heartbeats (the bus stays the caller's)."""
        for d in self.drives.values():
            d.shutdown()

    def drop_bus(self) -> None:
        """The bus is lost: close it; the drives run on, deaf and mute, until
        :meth:`replace_bus` (call :meth:`advance_only` meanwhile)."""
        self.close()
        bus, self.bus, self.network.bus = self.bus, None, None
        with contextlib.suppress(Exception):
            bus.shutdown()

    def replace_bus(self, bus: Any) -> None:
        """Carry on over ``bus`` (a re-opened interface)."""
        self.bus = self.network.bus = bus
        for d in self.drives.values():
            d.bus_replaced()

    def advance_only(self) -> None:
        """A round without a bus: clocks, injections and wheels only."""
        now = self._clock()
        self._run_schedule(now)
        self._advance(now)

    def _run_schedule(self, now: float) -> None:
        assert self.t0 is not None
        while self._schedule and now >= self.t0 + self._schedule[0].t_s:
            s = self._schedule.pop(0)
            log.info("injecting %s into the %s drive", s.what, s.wheel)
            self.drives[s.wheel].apply(s.what, now)

    def _advance(self, now: float) -> None:
        for d in self.drives.values():
            d.update(now)
        self.wheels.advance(now, {w: d.demand for w, d in self.drives.items()})
        for w, d in self.drives.items():
            d.measured(self.wheels.velocity(w), self.wheels.position(w))

    def _dispatch(self, msg: can.Message) -> None:
        if msg.is_error_frame or msg.is_remote_frame:
            return
        try:
            self.network.notify(msg.arbitration_id, msg.data, msg.timestamp)
        except (SdoAbortedError, KeyError, ValueError, struct.error) as e:
            self.dispatch_errors += 1
            log.warning("drive frame 0x%03X not handled: %s", msg.arbitration_id, e)
