"""One CiA 402 wheel drive as candrive sees it: what it reports, and its bring-up and
supervision.

Theory of operation
-------------------
:class:`NodeWatch` is the passive half, shared with replay: it reads a drive's
heartbeats, EMCYs and statuswords (from TPDO1, on every one) and says what happened
as :class:`~candrive.devices.events.DeviceEvent` s: ``state`` (the power state
changed), ``emcy``, ``bootup``, ``lost`` (its heartbeat is late, or it reports an NMT
state other than operational after it was operational).

:class:`Cia402Node` is the active half, the drive core's: a machine of
:class:`Phase` s whose transitions are one table (:data:`PHASES`), driven by the
facts the watch finds and by the drive core's commands (ESTOP, CLEAR_FAULT, stop):

* *configuring*: NMT enter pre-operational, the SDO writes of the bring-up
  (:func:`~candrive.devices.cia402.bringup_writes`), 0x6061 read back, with
  ``drive.pdo: keep`` the PDOs read and checked, NMT start;
* *enabling*: the walk to Operation enabled (fault reset on a rising edge of bit 7,
  Shutdown, Switch on, Enable operation), in RPDO1's controlword every tick, target 0;
* *operating*: controlword Enable operation, the target the controller asks for;
  any fall from Operation enabled is a fault, a late heartbeat or a boot-up a loss.

A bring-up that fails (an SDO abort, no answer, no Operation enabled within
``drive.bringup_timeout_s``) is retried at start after :data:`RETRY_S`; after
CLEAR_FAULT it leaves the drive lost until the next CLEAR_FAULT.  Pure: times are
arguments, frames are (COB-ID, data) pairs.
"""

from __future__ import annotations

import logging
from collections.abc import Mapping
from dataclasses import dataclass
from enum import Enum
from types import MappingProxyType

from candrive.devices import canopen as co
from candrive.devices import cia402 as ds
from candrive.devices.cia402_pdo import Cia402Pdos, WheelPdos
from candrive.devices.events import DeviceEvent, Health, HeartbeatWatch
from candrive.frames import OutFrame

__all__ = ["PHASES", "RETRY_S", "Cia402Node", "Input", "NodeSettings", "NodeWatch", "Phase"]

RETRY_S = 2.0  # a failed bring-up at start is tried again after this
_RESET_HOLD_TICKS = 3  # fault reset: bit 7 low this many ticks, then high as long

Frame = tuple[int, bytes]


@dataclass(frozen=True, slots=True)
class NodeSettings:
    """What one drive's machine needs of the config (``drive.*``)."""

    wheel: str
    node: int
    heartbeat_s: float
    heartbeat_timeout_s: float
    master_node: int
    master_timeout_s: float
    on_master_loss: int  # 0x6007
    mode: ds.Mode
    sync: bool
    event_timer_ms: int
    configure_pdos: bool
    sdo_timeout_s: float
    bringup_timeout_s: float

    @property
    def who(self) -> str:
        return f"{self.wheel} drive (node {self.node})"

    def layouts(self) -> tuple[ds.PdoLayout, ...]:
        return ds.pdo_layouts(self.node, self.mode, self.sync, self.event_timer_ms)


class NodeWatch(HeartbeatWatch):
    """See the module docstring.  ``t``: seconds (any origin, one per run)."""

    def __init__(self, wheel: str, node: int, heartbeat_timeout_s: float) -> None:
        super().__init__(wheel, f"{wheel} drive (node {node})", heartbeat_timeout_s)
        self.node = node
        self.nmt: co.NmtState | None = None
        self.state: ds.DriveState | None = None
        self.statusword: int | None = None
        self.last_emcy: co.Emcy | None = None
        self.was_operational = False
        self.warning = False  # statusword bit 7

    def heartbeat(self, data: bytes | bytearray, t: float) -> list[DeviceEvent]:
        hb = co.parse_heartbeat(data)
        if hb is None:
            return []
        out = self.heard(t, hb.raw)
        if hb.state is co.NmtState.BOOTUP:
            self.nmt = co.NmtState.BOOTUP
            self.state = None
            self.statusword = None
            self.was_operational = False
            out.append(self._event(t, "bootup", 0, "boot-up message", logging.WARNING))
            return out
        if hb.state is not self.nmt:
            prev, self.nmt = self.nmt, hb.state
            if hb.state is co.NmtState.OPERATIONAL:
                self.was_operational = True
            elif self.was_operational and prev is co.NmtState.OPERATIONAL:
                name = hb.state.name.lower().replace("_", "-") if hb.state else f"0x{hb.raw:02X}"
                self.was_operational = False
                out.append(
                    self._event(
                        t,
                        "lost",
                        hb.raw,
                        f"reports NMT state {name}, not operational",
                        logging.ERROR,
                    )
                )
        return out

    def emcy(self, data: bytes | bytearray, t: float) -> list[DeviceEvent]:
        e = co.parse_emcy(data)
        if e is None:
            return []
        self.last_emcy = None if e.reset else e
        if e.reset:
            return [self._event(t, "emcy", 0, "EMCY 0x0000: the drive's error is reset")]
        return [self._event(t, "emcy", e.code, e.text(), logging.WARNING)]

    def status(self, statusword: int, t: float) -> list[DeviceEvent]:
        """A statusword (TPDO1's, or an SDO read's)."""
        sw = int(statusword) & 0xFFFF
        self.warning = bool(sw & ds.SW_WARNING)
        if sw == self.statusword:
            return []
        self.statusword = sw
        state = ds.state_of(sw)
        if state is self.state:
            return []
        prev, self.state = self.state, state
        was = f" (was {prev.value})" if prev is not None else ""
        level = logging.WARNING if state in (_FAULTY | {None}) else logging.INFO
        return [self._event(t, "state", sw, f"{ds.statusword_text(sw)}{was}", level)]


_FAULTY = frozenset({ds.DriveState.FAULT, ds.DriveState.FAULT_REACTION_ACTIVE})


class Phase(Enum):
    """Where candrive is with one drive."""

    WAITING = "waiting"  # bring-up not started, or to be retried
    CONFIGURING = "configuring"  # NMT and SDO steps
    ENABLING = "enabling"  # NMT started, walking to Operation enabled
    OPERATING = "operating"
    FAULT = "fault"  # the drive reports a fault; CLEAR_FAULT resets it
    QUICK_STOPPED = "quick stopped"  # candrive's ESTOP
    LOST = "lost"  # late heartbeat, NMT state, boot-up, failed re-bring-up
    STOPPING = "stopping"  # the stop sequence
    STOPPED = "stopped"


class Input(Enum):
    """What moves a drive's machine."""

    BRING_UP = "bring up"  # start, or a retry
    CONFIGURED = "configured"  # NMT started
    ENABLED = "enabled"  # Operation enabled
    FAILED = "failed"  # bring-up failed, to be retried (at start)
    FAILED_AFTER_CLEAR = "failed after clear"  # bring-up failed after CLEAR_FAULT
    FAULT = "fault"
    LOST = "lost"
    QUICK_STOP = "quick stop"  # ESTOP
    CLEAR = "clear"  # CLEAR_FAULT
    STOP = "stop"
    STOPPED = "stopped"  # the stop sequence's end


_P, _I = Phase, Input
#: phase → {input → next phase}; an input missing from a phase's row changes nothing
PHASES: Mapping[Phase, Mapping[Input, Phase]] = MappingProxyType(
    {
        _P.WAITING: {_I.BRING_UP: _P.CONFIGURING, _I.STOP: _P.STOPPED},
        _P.CONFIGURING: {
            _I.CONFIGURED: _P.ENABLING,
            _I.FAILED: _P.WAITING,
            _I.FAILED_AFTER_CLEAR: _P.LOST,
            _I.STOP: _P.STOPPED,
        },
        _P.ENABLING: {
            _I.ENABLED: _P.OPERATING,
            _I.FAILED: _P.WAITING,
            _I.FAILED_AFTER_CLEAR: _P.LOST,
            _I.LOST: _P.LOST,
            _I.QUICK_STOP: _P.QUICK_STOPPED,
            _I.STOP: _P.STOPPING,
        },
        _P.OPERATING: {
            _I.FAULT: _P.FAULT,
            _I.LOST: _P.LOST,
            _I.QUICK_STOP: _P.QUICK_STOPPED,
            _I.STOP: _P.STOPPING,
        },
        _P.FAULT: {_I.CLEAR: _P.ENABLING, _I.LOST: _P.LOST, _I.STOP: _P.STOPPING},
        _P.QUICK_STOPPED: {
            _I.CLEAR: _P.ENABLING,
            _I.FAULT: _P.FAULT,
            _I.LOST: _P.LOST,
            _I.STOP: _P.STOPPING,
        },
        _P.LOST: {_I.CLEAR: _P.CONFIGURING, _I.STOP: _P.STOPPED},
        _P.STOPPING: {_I.STOPPED: _P.STOPPED},
        _P.STOPPED: {},
    }
)

_HEALTH = {
    _P.WAITING: Health.NOT_READY,
    _P.CONFIGURING: Health.NOT_READY,
    _P.ENABLING: Health.NOT_READY,
    _P.OPERATING: Health.OPERATING,
    _P.FAULT: Health.FAULT,
    _P.QUICK_STOPPED: Health.QUICK_STOPPED,
    _P.LOST: Health.LOST,
    _P.STOPPING: Health.STOPPED,
    _P.STOPPED: Health.STOPPED,
}
# the phases in which the drive has been started and its heartbeat is watched
_SUPERVISED = frozenset({_P.ENABLING, _P.OPERATING, _P.FAULT, _P.QUICK_STOPPED})
# RPDO1's controlword in the phases with one fixed (None: no RPDO1, not started); a
# drive that is lost may still be enabled and listening: Quick stop
_PHASE_CONTROLWORD: Mapping[Phase, int | None] = MappingProxyType(
    {
        _P.WAITING: None,
        _P.CONFIGURING: None,
        _P.STOPPED: None,
        _P.LOST: ds.CW_QUICK_STOP,
        _P.OPERATING: ds.CW_ENABLE_OPERATION,
        _P.QUICK_STOPPED: ds.CW_QUICK_STOP,
    }
)
# the stop sequence, one controlword per tick (docs/cia402.md, "Stopping"): a drive in
# operation gets target 0 for 3 ticks, then Disable operation and Shutdown
STOP_SEQUENCE = (
    ds.CW_ENABLE_OPERATION,
    ds.CW_ENABLE_OPERATION,
    ds.CW_ENABLE_OPERATION,
    ds.CW_DISABLE_OPERATION,
    ds.CW_SHUTDOWN,
)
# ... and one that was not operating is never enabled by it: a quick-stopped drive stays
# in Quick stop active (holding, or disabling itself by its 0x605A), a faulted one stays
# disabled, one half-way through its enable walk is shut down
_CLEAR_DOES = {
    Phase.FAULT: "fault reset and enable",
    Phase.QUICK_STOPPED: "enable from Quick stop",
    Phase.LOST: "bring-up again",
}  # what CLEAR_FAULT does in the phases it moves
STOP_OTHERWISE: Mapping[Phase, int] = MappingProxyType(
    {
        Phase.QUICK_STOPPED: ds.CW_QUICK_STOP,
        Phase.FAULT: ds.CW_DISABLE_VOLTAGE,
        Phase.ENABLING: ds.CW_SHUTDOWN,
    }
)


@dataclass(frozen=True, slots=True)
class _Nmt:
    command: co.NmtCommand


@dataclass(frozen=True, slots=True)
class _Check:
    """An SDO read whose value must be ``expect`` (masked by ``mask``)."""

    request: co.SdoRequest
    expect: int
    mask: int
    why: str


_Step = _Nmt | co.SdoRequest | _Check


def _plan(s: NodeSettings) -> tuple[_Step, ...]:
    """The configuring phase's steps, in order: NMT enter pre-operational, the bring-up's
    SDO writes, 0x6061 read back, with ``drive.pdo: keep`` the PDOs read and checked,
    NMT start."""
    layouts = s.layouts()
    writes = ds.bringup_writes(
        heartbeat_ms=round(s.heartbeat_s * 1000),
        master_node=s.master_node,
        master_timeout_ms=round(s.master_timeout_s * 1000),
        on_master_loss=s.on_master_loss,
        mode=s.mode,
        layouts=layouts if s.configure_pdos else None,
    )
    steps: list[_Step] = [_Nmt(co.NmtCommand.ENTER_PRE_OPERATIONAL), *writes]
    steps.append(
        _Check(
            co.SdoRequest(0x6061, 0, "modes of operation display"),
            s.mode.code,
            0xFF,
            f"the drive is not in {s.mode.name} mode ({s.mode.code}) after 0x6060 was "
            "written: does it support the mode?",
        )
    )
    if not s.configure_pdos:
        for req, want in ds.keep_reads(layouts):
            cob_id = req.sub == 1 and req.index in (0x1400, 0x1800, 0x1801)
            # a COB-ID's bit 30 (no RTR) is the drive's business; bit 31 must be clear
            steps.append(
                _Check(
                    req,
                    want,
                    0xBFFFFFFF if cob_id else 0xFFFFFFFF,
                    "drive.pdo is keep, and the drive's PDO differs from what candrive "
                    'decodes (docs/cia402.md, "PDOs"): map it so, or use pdo: configure',
                )
            )
    steps.append(_Nmt(co.NmtCommand.START))
    return tuple(steps)


def _walk_step(state: ds.DriveState | None, reset_ticks: int, bits: int) -> tuple[int, int]:
    """One tick of the walk to Operation enabled from ``state`` (the last statusword's):
    the controlword (the mode's ``bits`` with Enable operation) and the fault reset's
    tick count.  The reset acts on bit 7's rising edge: low for a few ticks, then high;
    an automatic state (not ready, fault reaction) is waited out with Disable voltage."""
    if state is ds.DriveState.FAULT:
        reset_ticks += 1
        high = reset_ticks > _RESET_HOLD_TICKS
        if reset_ticks >= 2 * _RESET_HOLD_TICKS:
            reset_ticks = 0
        return (ds.CW_FAULT_RESET if high else ds.CW_DISABLE_VOLTAGE), reset_ticks
    if state is None:
        return ds.CW_DISABLE_VOLTAGE, 0
    nxt = ds.TOWARD_ENABLED.get(state)
    cw = ds.TRANSITIONS.get((state, nxt)) if nxt is not None else None
    if state is ds.DriveState.OPERATION_ENABLED:
        cw = ds.CW_ENABLE_OPERATION
    if cw is None:
        return ds.CW_DISABLE_VOLTAGE, 0
    return cw | (bits if cw == ds.CW_ENABLE_OPERATION else 0), 0


def _fault_reason(watch: NodeWatch, state: ds.DriveState | None) -> tuple[str, int]:
    """Why an operating (or quick-stopped) drive is taken as faulted, and the code logged
    (its last EMCY's, else the statusword)."""
    sw = watch.statusword or 0
    e = watch.last_emcy
    if state in _FAULTY:
        why = f"in {state.value if state else '?'} (statusword 0x{sw:04X})"
        why += f"; {e.text()}" if e is not None else "; no EMCY: reading its error code (0x603F)"
    else:
        name = state.value if state is not None else "no state"
        why = f"fell from Operation enabled to {name} (statusword 0x{sw:04X})"
        if state is ds.DriveState.SWITCH_ON_DISABLED:
            why += ": its enable or safe-torque-off input, or a command from another master"
    return why, (e.code if e is not None else sw)


class _Configuring:
    """The configuring phase's steps (:func:`_plan`), one at a time: each SDO request
    answered (or timed out, by the node's client) before the next is sent."""

    def __init__(self, s: NodeSettings, sdo: co.SdoClient) -> None:
        self.s = s
        self.sdo = sdo
        self.steps = _plan(s)
        self.step = 0

    @property
    def writes(self) -> tuple[co.SdoRequest, ...]:
        """Every SDO request of the steps, in order."""
        return tuple(
            st if isinstance(st, co.SdoRequest) else st.request
            for st in self.steps
            if not isinstance(st, _Nmt)
        )

    @property
    def done(self) -> bool:
        return self.step >= len(self.steps)

    def restart(self) -> None:
        self.step = 0
        self.sdo.cancel()

    def advance(self, t: float) -> tuple[list[Frame], bool]:
        """The frames of the steps up to the next SDO request (sent now, at ``t``); True
        once NMT start has gone out: configured."""
        out: list[Frame] = []
        while not self.done:
            st = self.steps[self.step]
            if isinstance(st, _Nmt):
                out.append(co.nmt_frame(st.command, self.s.node))
                self.step += 1
                if st.command is co.NmtCommand.START:
                    return out, True
                continue
            req = st.request if isinstance(st, _Check) else st
            out.append((co.cob("sdo_rx", self.s.node), self.sdo.start(req, t)))
            break
        return out, False

    def answered(self, outcome: co.SdoOutcome) -> str | None:
        """The answer to the current step's request: None when it holds (the step is
        done), else why the bring-up fails (an abort, no answer, a value read that is
        not the one expected)."""
        if not outcome.ok:
            return outcome.text(self.s.sdo_timeout_s)
        st = self.steps[self.step]
        v = outcome.value
        if isinstance(st, _Check) and v is not None and (v & st.mask) != (st.expect & st.mask):
            return f"{st.request.label()} reads 0x{v:X}, expected 0x{st.expect:X}: {st.why}"
        self.step += 1
        return None


class Cia402Node:
    """See the module docstring.  The drive core calls :meth:`frame` with each of the
    drive's frames, :meth:`status` with each TPDO1 statusword, :meth:`tick` every
    control tick (the frames to send), :meth:`command` for its RPDO1, and reads
    :attr:`health`.  Events accumulate in :attr:`events` for the core to log and drain.
    ``pdo``/``pdos``: its PDOs and the robot's packer (None: bring-up only, as
    ``check`` lists it)."""

    def __init__(
        self, s: NodeSettings, pdo: WheelPdos | None = None, pdos: Cia402Pdos | None = None
    ) -> None:
        self.s = s
        self.wheel = s.wheel
        self.who = s.who
        self._pdo = pdo
        self._pdos = pdos
        self.watch = NodeWatch(s.wheel, s.node, s.heartbeat_timeout_s)
        self.phase = Phase.WAITING
        self.events: list[DeviceEvent] = []
        self.sdo = co.SdoClient(s.node, s.sdo_timeout_s)
        self._cfg = _Configuring(s, self.sdo)
        self._started_t = 0.0  # the bring-up's first request
        self._retry_at = 0.0  # WAITING: when to try again
        self._tries = 0
        self._after_clear = False  # this bring-up or enable walk follows CLEAR_FAULT
        self._reset_ticks = 0  # fault reset: ticks of bit 7 low (then high)
        self._stop_tick = 0
        self._stop_from = Phase.OPERATING  # STOPPING: the phase it stopped from
        self._estop = False  # ESTOP latched: an enable walk ends in Quick stop
        self._out: list[Frame] = []
        self._walk_cw = ds.CW_DISABLE_VOLTAGE
        self._seen_operational = False  # a heartbeat said operational since NMT start
        self._fault_code_read = False

    @property
    def writes(self) -> tuple[co.SdoRequest, ...]:
        """Every SDO request of the bring-up, in order (``candrive check``)."""
        return self._cfg.writes

    # ------------------------------------------------------------------ state
    @property
    def health(self) -> Health:
        return _HEALTH[self.phase]

    @property
    def warning(self) -> bool:
        """The drive reports a warning (statusword bit 7) while operating."""
        return self.phase is Phase.OPERATING and self.watch.warning

    @property
    def controlword(self) -> int | None:
        """RPDO1's controlword now; None: send this drive no RPDO1 (it is not started)."""
        p = self.phase
        if p is Phase.ENABLING:
            return self._walk_cw
        if p is Phase.STOPPING:
            other = STOP_OTHERWISE.get(self._stop_from)
            if other is not None:
                return other
            cw = STOP_SEQUENCE[min(self._stop_tick, len(STOP_SEQUENCE) - 1)]
            return cw | (self.s.mode.controlword_bits if cw == ds.CW_ENABLE_OPERATION else 0)
        if p is Phase.FAULT:
            # a drive in Fault gets Disable voltage (bit 7 low, ready for a reset's rising
            # edge); one that fell to another state (Quick stop active by its own input or
            # reaction, or a statusword with no state) Quick stop, so a ramp it is in is
            # not cut short (Disable voltage there would let its wheel coast)
            return ds.CW_DISABLE_VOLTAGE if self.watch.state in _FAULTY else ds.CW_QUICK_STOP
        fixed = _PHASE_CONTROLWORD[p]
        bits = self.s.mode.controlword_bits
        return fixed | bits if fixed == ds.CW_ENABLE_OPERATION else fixed

    @property
    def stopped(self) -> bool:
        return self.phase is Phase.STOPPED

    @property
    def where(self) -> str:
        """Where its bring-up is, in a word (``configuring``)."""
        return self.phase.value

    def command(self, v_mps: float | None) -> list[OutFrame]:
        """Its RPDO1 now: the controlword, and the target of ``v_mps`` (its side's speed,
        m/s) while it operates, else 0; none before it is started."""
        cw = self.controlword
        pdo, pdos = self._pdo, self._pdos
        if cw is None or pdo is None or pdos is None:
            return []
        target = 0
        if v_mps is not None and self.phase is Phase.OPERATING:
            target = pdos.target_raw(pdo, v_mps)
        return [OutFrame(pdo.rpdo1.frame_id, pdos.rpdo1(pdo, cw, target), motion=target != 0)]

    def zero_frames(self) -> list[OutFrame]:
        """``candrive zero``: RPDO1 with Quick stop and target 0, and the same
        controlword by SDO (a drive whose PDOs are not running still takes it)."""
        pdo, pdos = self._pdo, self._pdos
        assert pdo is not None and pdos is not None
        req = co.SdoRequest(0x6040, 0, "controlword", 2, ds.CW_QUICK_STOP)
        return [
            OutFrame(pdo.rpdo1.frame_id, pdos.rpdo1(pdo, ds.CW_QUICK_STOP, 0)),
            OutFrame(co.cob("sdo_rx", self.s.node), req.frame_data()),
        ]

    def _say(self, t: float, event: str, code: int | None, text: str, level: int) -> None:
        self.events.append(
            DeviceEvent(t, self.s.wheel, event, code, f"{self.s.who}: {text}", level)
        )

    def _bringup(self, t: float, text: str, level: int = logging.INFO) -> None:
        self._say(t, "bringup", None, text, level)

    def _go(self, inp: Input, t: float) -> bool:
        """Take ``inp`` by :data:`PHASES`; False (nothing changes) when the phase has no
        such transition."""
        nxt = PHASES[self.phase].get(inp)
        if nxt is None:
            return False
        was, self.phase = self.phase, nxt
        if nxt is Phase.CONFIGURING:
            self._begin_bringup(t)
        elif nxt is Phase.ENABLING:
            self.watch.expect(t)  # its heartbeat is watched from here, heard or not
            self._reset_ticks = 0
            self._walk_cw = ds.CW_DISABLE_VOLTAGE
            if inp is Input.CLEAR:
                self._started_t = t
                self._after_clear = True
        elif nxt is Phase.WAITING:
            self._retry_at = t + RETRY_S
        elif nxt is Phase.STOPPING:
            self._stop_tick = 0
            self._stop_from = was
        elif nxt is Phase.LOST:
            # once, by SDO too: a drive whose PDOs stopped (pre-operational) takes it
            req = co.SdoRequest(0x6040, 0, "controlword", 2, ds.CW_QUICK_STOP)
            self._out.append((co.cob("sdo_rx", self.s.node), req.frame_data()))
        elif nxt is Phase.FAULT:
            self._fault_code_read = False
        return True

    def _begin_bringup(self, t: float) -> None:
        self._cfg.restart()
        self._started_t = t
        self._tries += 1
        self._seen_operational = False

    # ------------------------------------------------------------------ input
    def frame(self, function: str, data: bytes | bytearray, t: float) -> None:
        """One of the drive's frames (by its function in the pre-defined connection
        set: ``heartbeat``, ``emcy``, ``sdo_tx``, a TPDO without feedback)."""
        if function == "heartbeat":
            self._heartbeat(data, t)
        elif function == "emcy":
            evs = self.watch.emcy(data, t)
            self.events.extend(evs)
        elif function == "sdo_tx":
            outcome, abort = self.sdo.receive(data)
            if abort is not None:
                self._out.append((co.cob("sdo_rx", self.s.node), abort))
            if outcome is not None:
                self._sdo_done(outcome, t)

    def _heartbeat(self, data: bytes | bytearray, t: float) -> None:
        evs = self.watch.heartbeat(data, t)
        self.events.extend(evs)
        nmt = self.watch.nmt
        if nmt is co.NmtState.OPERATIONAL:
            self._seen_operational = True
        for e in evs:
            if e.event == "bootup":
                if self.phase is Phase.CONFIGURING:  # it restarted: our writes are gone
                    self._bringup(t, "booted during bring-up: starting again", logging.WARNING)
                    self._begin_bringup(t)
                elif self.phase in _SUPERVISED:
                    self._lose(
                        t, "booted again (a power loss or a reset): it must be brought up anew"
                    )
            elif e.event == "lost" and self.phase in _SUPERVISED:
                self._lose(t, e.text.split(": ", 1)[1])

    def status(self, statusword: int, t: float) -> None:
        """A statusword from TPDO1 (every one)."""
        evs = self.watch.status(statusword, t)
        self.events.extend(evs)
        state = self.watch.state
        if self.phase is Phase.ENABLING and state is ds.DriveState.OPERATION_ENABLED:
            self._go(Input.ENABLED, t)
            clear = " after CLEAR_FAULT" if self._after_clear else ""
            self._after_clear = False
            self._bringup(t, f"in Operation enabled{clear} ({t - self._started_t:.2f} s): driving")
        elif (self.phase is Phase.OPERATING and state is not ds.DriveState.OPERATION_ENABLED) or (
            self.phase is Phase.QUICK_STOPPED and state in _FAULTY
        ):
            self._fault(t, state)

    def _fault(self, t: float, state: ds.DriveState | None) -> None:
        why, code = _fault_reason(self.watch, state)
        self._go(Input.FAULT, t)
        self._say(t, "fault", code, why, logging.ERROR)

    def _lose(self, t: float, why: str) -> None:
        if self._go(Input.LOST, t):
            self.sdo.cancel()
            self._say(t, "lost", None, f"lost: {why}", logging.ERROR)

    # ------------------------------------------------------------------ commands
    def start(self, t: float) -> None:
        """Begin the bring-up (at start)."""
        self._go(Input.BRING_UP, t)

    def quick_stop(self, t: float) -> None:
        """ESTOP: Quick stop (controlword 0x02) from the next tick; a drive still being
        brought up goes to Quick stop once its enable walk begins (until CLEAR_FAULT)."""
        self._estop = True
        if self._go(Input.QUICK_STOP, t):
            self._say(t, "quickstop", ds.CW_QUICK_STOP, "Quick stop (ESTOP)", logging.WARNING)

    def clear(self, t: float) -> None:
        """CLEAR_FAULT: a faulted drive is reset and enabled, a quick-stopped one enabled,
        a lost one brought up again."""
        was = self.phase
        self._estop = False
        if self._go(Input.CLEAR, t):
            self._after_clear = True
            self._bringup(t, f"CLEAR_FAULT: {_CLEAR_DOES[was]}")

    def stop(self, t: float) -> None:
        """The stop sequence: zero for 3 ticks, Disable operation, Shutdown."""
        self._go(Input.STOP, t)

    # ------------------------------------------------------------------ tick
    def tick(self, t: float) -> list[Frame]:
        """The frames to send now (NMT, SDO requests and aborts); :attr:`controlword` is
        read after it."""
        if self.phase in _SUPERVISED:
            for e in self.watch.tick(t):
                self.events.append(e)
                self._lose(t, e.text.split(": ", 1)[1])
        p = self.phase
        if p is Phase.WAITING and self._tries and t >= self._retry_at:
            self._go(Input.BRING_UP, t)
        if self.phase is Phase.CONFIGURING:
            self._configure(t)
        elif self.phase is Phase.ENABLING:
            if self._estop:  # ESTOP came during its bring-up
                self.quick_stop(t)
            else:
                self._walk(t)
        elif self.phase is Phase.FAULT:
            self._read_fault_code(t)
        elif self.phase is Phase.STOPPING:
            self._stop_tick += 1
            if self._stop_tick >= len(STOP_SEQUENCE):
                self._go(Input.STOPPED, t)
        if self.phase is not Phase.CONFIGURING:
            self._sdo_timeout(t)
        out, self._out = self._out, []
        return out

    def _fail(self, t: float, why: str) -> None:
        self.sdo.cancel()
        if self._after_clear:
            self._after_clear = False
            self._go(Input.FAILED_AFTER_CLEAR, t)
            text = f"bring-up after CLEAR_FAULT failed: {why}; lost until CLEAR_FAULT tries again"
            self._bringup(t, text, logging.ERROR)
        else:
            self._go(Input.FAILED, t)
            text = f"bring-up failed (try {self._tries}): {why}; trying again in {RETRY_S:g} s"
            self._bringup(t, text, logging.WARNING)

    def _configure(self, t: float) -> None:
        if t - self._started_t > self.s.bringup_timeout_s:
            self._fail(
                t,
                f"not configured within drive.bringup_timeout_s {self.s.bringup_timeout_s:g} s",
            )
            return
        if self.sdo.pending is not None:
            outcome, abort = self.sdo.tick(t)
            if abort is not None:
                self._out.append((co.cob("sdo_rx", self.s.node), abort))
            if outcome is not None:
                self._sdo_done(outcome, t)
            return
        frames, started = self._cfg.advance(t)
        self._out += frames
        if started:
            self._go(Input.CONFIGURED, t)
            self._bringup(t, "configured, NMT start: enabling")

    def _sdo_done(self, outcome: co.SdoOutcome, t: float) -> None:
        if self.phase is Phase.FAULT:
            self._fault_code(outcome, t)
            return
        if self.phase is not Phase.CONFIGURING or self._cfg.done:
            return
        why = self._cfg.answered(outcome)
        if why is not None:
            self._fail(t, why)
            return
        self._configure(t)

    def _walk(self, t: float) -> None:
        """One tick of the walk to Operation enabled: the controlword for the state the
        last statusword showed."""
        if t - self._started_t > self.s.bringup_timeout_s:
            sw = self.watch.statusword
            last = "no statusword (TPDO1) yet" if sw is None else ds.statusword_text(sw)
            if not self._seen_operational and self.watch.last_heartbeat is None:
                last += "; no heartbeat either"
            self._fail(
                t,
                f"not in Operation enabled within drive.bringup_timeout_s "
                f"{self.s.bringup_timeout_s:g} s ({last})",
            )
            return
        self._walk_cw, self._reset_ticks = _walk_step(
            self.watch.state, self._reset_ticks, self.s.mode.controlword_bits
        )

    def _read_fault_code(self, t: float) -> None:
        """A fault without an EMCY: its error code is read once (0x603F)."""
        if self._fault_code_read or self.watch.last_emcy is not None:
            return
        if self.sdo.pending is None:
            self._fault_code_read = True
            req = co.SdoRequest(0x603F, 0, "error code")
            self._out.append((co.cob("sdo_rx", self.s.node), self.sdo.start(req, t)))

    def _fault_code(self, outcome: co.SdoOutcome, t: float) -> None:
        if outcome.ok and outcome.value is not None:
            code = outcome.value
            self._say(
                t,
                "fault",
                code,
                f"error code 0x{code:04X} {co.emcy_meaning(code)} (0x603F)",
                logging.ERROR,
            )
        else:
            self._say(t, "fault", None, outcome.text(self.s.sdo_timeout_s), logging.WARNING)

    def _sdo_timeout(self, t: float) -> None:
        """A pending SDO request outside configuring (the fault's code) that timed out."""
        outcome, abort = self.sdo.tick(t)
        if abort is not None:
            self._out.append((co.cob("sdo_rx", self.s.node), abort))
        if outcome is not None and self.phase is Phase.FAULT:
            self._fault_code(outcome, t)
