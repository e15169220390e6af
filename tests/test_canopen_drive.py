"""The simulated CiA 402 drive against python canopen's own master side (``RemoteNode``,
``BaseNode402``, its NMT master and SDO client) on a virtual bus: the EDS, the state
machine's table against canopen's ``State402``, boot-up, heartbeat and NMT, SDO and each
abort, PDO remapping, the walk to Operation enabled and back, the velocity profile, quick
stop, faults and EMCY, power loss, safe torque off, the consumer heartbeat's reaction,
SYNC.  Waits are on conditions, never on wall time alone."""

from __future__ import annotations

import struct
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field, replace
from typing import Any

import can
import canopen
import pytest
from canopen.profiles.p402 import BaseNode402, State402

from candrive.sim.canopen_drive import (
    EDS_PATH,
    EMCY_HEARTBEAT,
    EMCY_STO,
    TRANSITIONS,
    Command,
    DriveBus,
    DriveSpec,
    DriveWarning,
    Fault,
    Hang,
    HeartbeatStop,
    IdealWheels,
    PowerLoss,
    SafeTorqueOff,
    Scheduled,
    SimDrive,
    State,
    decode_controlword,
    error_register,
    state_of,
    transition,
)

MASTER = 0x7F  # candrive's default node ID (drive.master_node)
# a drive commissioned with quick ramps (units/s^2), so that tests spend little time
QUICK = {(0x6083, 0): 100_000, (0x6084, 0): 100_000, (0x6085, 0): 200_000}
TIMEOUT = 20.0  # for conditions; a loaded machine may take long, an idle one never does


def wait_for(cond: Callable[[], Any], what: str, timeout: float = TIMEOUT) -> Any:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        got = cond()
        if got:
            return got
        time.sleep(0.005)
    raise AssertionError(f"timed out waiting for {what}")


class Frames(can.Listener):
    """Every frame the master's network sees, with its receive time."""

    def __init__(self) -> None:
        self.frames: list[tuple[float, int, bytes]] = []

    def on_message_received(self, msg: can.Message) -> None:
        self.frames.append((time.monotonic(), msg.arbitration_id, bytes(msg.data)))

    def of(self, can_id: int, since: float = -1.0) -> list[tuple[float, bytes]]:
        return [(t, d) for t, i, d in list(self.frames) if i == can_id and t >= since]


@dataclass
class Rig:
    """Drives on a virtual bus and python canopen's master on the same channel."""

    specs: list[DriveSpec]
    schedule: list[Scheduled] = field(default_factory=list)
    channel: str = field(default_factory=lambda: f"cia402-{uuid.uuid4().hex}")

    def __post_init__(self) -> None:
        self.master = canopen.Network()
        self.master.NOTIFIER_CYCLE = 0.05  # a quick disconnect
        self.master.connect(interface="virtual", channel=self.channel)
        self.seen = Frames()
        assert self.master.notifier is not None
        self.master.notifier.add_listener(self.seen)
        self.nodes: dict[str, BaseNode402] = {}
        for s in self.specs:
            n = BaseNode402(s.node_id, str(EDS_PATH))
            n.sdo.RESPONSE_TIMEOUT = 3.0  # a starved drive thread, not a lost frame
            for name in (
                "TIMEOUT_SWITCH_STATE_FINAL",
                "TIMEOUT_SWITCH_STATE_SINGLE",
                "TIMEOUT_CHECK_TPDO",
                "TIMEOUT_SWITCH_OP_MODE",
            ):
                setattr(n, name, 10.0)
            self.master.add_node(n)
            self.nodes[s.wheel] = n
        self.bus = can.Bus(interface="virtual", channel=self.channel)
        self.sim = DriveBus(self.bus, self.specs, schedule=self.schedule)
        self.hb: Any = None

    def drive(self, wheel: str = "left") -> SimDrive:
        return self.sim.drives[wheel]

    def node(self, wheel: str = "left") -> BaseNode402:
        return self.nodes[wheel]

    def master_heartbeat(self, period_s: float = 0.02) -> None:
        self.hb = self.master.send_periodic(0x700 + MASTER, [0x05], period_s)

    def stop_master_heartbeat(self) -> None:
        self.hb.stop()

    def operational(self, wheel: str = "left", mode: str = "PROFILED VELOCITY") -> BaseNode402:
        """Pre-operational to Operation enabled, as a master brings a drive up."""
        n = self.node(wheel)
        n.sdo[0x6060].raw = {"PROFILED VELOCITY": 3, "VELOCITY": 2}.get(mode, 9)
        n.nmt.state = "OPERATIONAL"
        wait_for(lambda: self.drive(wheel).nmt_state == "OPERATIONAL", "operational")
        n.setup_402_state_machine()
        n.state = "OPERATION ENABLED"
        return n

    def close(self) -> None:
        if self.hb is not None:
            self.hb.stop()
        self.master.disconnect()
        self.bus.shutdown()


@pytest.fixture
def rig_of() -> Iterator[Callable[..., Rig]]:
    rigs: list[tuple[Rig, Any]] = []

    def make(*specs: DriveSpec, schedule: list[Scheduled] | None = None) -> Rig:
        r = Rig(list(specs) or [DriveSpec("left", 1, stored=QUICK)], schedule or [])
        cm = r.sim.running()
        cm.__enter__()
        rigs.append((r, cm))
        for s in r.specs:  # past the boot's initialisation
            if not s.silent:
                d = r.drive(s.wheel)
                wait_for(lambda d=d: d.state is not State.NOT_READY_TO_SWITCH_ON, "booted")
        return r

    yield make
    for r, cm in rigs:
        cm.__exit__(None, None, None)
        r.close()


def emcy_seen(n: BaseNode402, code: int) -> canopen.emcy.EmcyError:
    """The first EMCY with ``code`` the master has logged (waiting for it)."""
    return wait_for(
        lambda: next((e for e in n.emcy.log if e.code == code), None), f"EMCY {code:04X}"
    )


def _set_target(n: BaseNode402, value: int) -> None:
    n.rpdo[1][0x60FF].raw = value
    n.rpdo[1].transmit()


def at_speed(r: Rig, value: int, wheel: str = "left") -> None:
    """Target ``value`` by RPDO1, and wait until the drive turns at it."""
    _set_target(r.node(wheel), value)
    d = r.drive(wheel)
    wait_for(lambda: d.velocity_actual == value, f"velocity {value}")


# ---------------------------------------------------------------- the EDS


def test_python_canopen_reads_the_eds_with_the_objects_a_wheel_drive_needs() -> None:
    od = canopen.import_od(str(EDS_PATH), 5)
    info = od.device_information
    assert info.nr_of_RXPDO == 2 and info.nr_of_TXPDO == 2
    u8, u16, u32, i8, i16, i32 = 0x5, 0x6, 0x7, 0x2, 0x3, 0x4
    # index: (data type, access, PDO-mappable)
    want = {
        0x1000: (u32, "ro", False),
        0x1001: (u8, "ro", True),
        0x1017: (u16, "rw", False),
        0x6007: (i16, "rw", False),
        0x603F: (u16, "ro", True),
        0x6040: (u16, "rw", True),
        0x6041: (u16, "ro", True),
        0x6042: (i16, "rw", True),
        0x605A: (i16, "rw", False),
        0x6060: (i8, "rw", True),
        0x6061: (i8, "ro", True),
        0x6064: (i32, "ro", True),
        0x606C: (i32, "ro", True),
        0x6083: (u32, "rw", True),
        0x6084: (u32, "rw", True),
        0x6085: (u32, "rw", True),
        0x60FF: (i32, "rw", True),
        0x6502: (u32, "ro", True),
    }
    for index, (dtype, access, mappable) in want.items():
        v = od[index]
        assert (v.data_type, v.access_type, v.pdo_mappable) == (dtype, access, mappable), hex(index)
    assert od[0x1016][1].data_type == u32 and od[0x1016][1].writable
    assert [od[0x1018][i].data_type for i in range(5)] == [u8, u32, u32, u32, u32]
    assert od[0x1018][4].default == 5  # the serial number is the node ID
    # the PDOs' defaults: candrive's configure mapping, at the node's COB-IDs
    assert od[0x1800][1].default == 0x185 and od[0x1801][1].default == 0x285
    assert od[0x1400][1].default == 0x205 and od[0x1401][1].default == 0x80000305
    assert [od[0x1A00][i].default for i in range(3)] == [2, 0x60410010, 0x60640020]
    assert [od[0x1A01][i].default for i in range(2)] == [1, 0x606C0020]
    assert [od[0x1600][i].default for i in range(3)] == [2, 0x60400010, 0x60FF0020]
    assert [od[0x1601][i].default for i in range(3)] == [2, 0x60400010, 0x60420010]
    assert od[0x6502].default == 0x106  # vl, pv, csv
    assert od[0x1000].default == 0x00020192  # CiA 402, a servo drive


# ---------------------------------------------------------------- the tables


def test_the_status_masks_are_python_canopens() -> None:
    assert {s.label: s.value for s in State} == State402.SW_MASK


def test_each_transition_python_canopen_commands_is_in_the_table() -> None:
    """canopen's ``State402.TRANSITIONTABLE`` (from, to) -> controlword: our decoding of
    that controlword takes ``from`` to ``to`` (automatic transitions aside)."""
    by_label = {s.label: s for s in State}
    checked = 0
    for (frm, to), cw in State402.TRANSITIONTABLE.items():
        if frm not in by_label or (
            cw == 0x00
            and frm
            in (
                "NOT READY TO SWITCH ON",
                "FAULT REACTION ACTIVE",
            )
        ):
            continue  # START, and the transitions no controlword makes
        command = decode_controlword(cw, 0x00)
        assert command is not None, (frm, to)
        got = transition(by_label[frm], command, quick_stop_option=6)
        assert got is not None and got[0] is by_label[to], (frm, to, hex(cw))
        checked += 1
    assert checked == 13


def test_the_table_against_the_standards_numbers() -> None:
    numbers = sorted({n for _, n in TRANSITIONS.values()})
    assert numbers == [2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12, 15, 16]
    # 16 only when the quick stop option keeps the drive in Quick stop active
    qsa, enable = State.QUICK_STOP_ACTIVE, Command.ENABLE_OPERATION
    assert transition(qsa, enable, 2) is None
    assert transition(qsa, enable, 5) == (State.OPERATION_ENABLED, 16)


@pytest.mark.parametrize(
    ("cw", "previous", "command"),
    [
        (0x06, 0x00, Command.SHUTDOWN),
        (0x0E, 0x00, Command.SHUTDOWN),
        (0x07, 0x06, Command.SWITCH_ON),
        (0x0F, 0x07, Command.ENABLE_OPERATION),
        (0x00, 0x0F, Command.DISABLE_VOLTAGE),
        (0x0D, 0x0F, Command.DISABLE_VOLTAGE),
        (0x02, 0x0F, Command.QUICK_STOP),
        (0x0B, 0x0F, Command.QUICK_STOP),
        (0x80, 0x00, Command.FAULT_RESET),
        (0x80, 0x80, None),  # held: no new edge
        (0x8F, 0x0F, Command.FAULT_RESET),
        (0x1F, 0x0F, Command.ENABLE_OPERATION),  # mode-specific bits do not matter
    ],
)
def test_controlword_commands(cw: int, previous: int, command: Command | None) -> None:
    assert decode_controlword(cw, previous) is command


def test_statusword_reads_back_each_state() -> None:
    for s in State:
        _, bits = s.value
        assert state_of(bits | 0x0210) is s  # bits 4 and 9 are outside both masks


def test_injections_name_their_codes_in_hex() -> None:
    assert str(Fault(0x2310)) == "Fault(code=0x2310)"
    assert str(DriveWarning(0x4210, 0.5)) == "DriveWarning(code=0x4210, seconds=0.5)"


def test_error_register_bits_by_code_class() -> None:
    assert error_register(0x2310) == 0x03  # current
    assert error_register(0x3210) == 0x05  # voltage
    assert error_register(0x4310) == 0x09  # temperature
    assert error_register(0x8130) == 0x11  # communication
    assert error_register(0xFF01) == 0x81  # manufacturer
    assert error_register(0x5441) == 0x01  # device hardware: generic only


# ---------------------------------------------------------------- boot-up, NMT, heartbeat


@pytest.mark.slow
def test_boot_up_then_heartbeat_at_0x1017_and_nmt_states(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 3))
    n = r.node()
    wait_for(lambda: r.seen.of(0x703), "the boot-up message")
    assert r.seen.of(0x703)[0][1] == b"\x00"
    assert n.sdo[0x1017].raw == 0
    n.sdo[0x1017].raw = 20
    assert n.nmt.wait_for_heartbeat(5) == "PRE-OPERATIONAL"
    n.nmt.state = "OPERATIONAL"
    wait_for(lambda: r.seen.of(0x703) and r.seen.of(0x703)[-1][1] == b"\x05", "operational")
    t0 = time.monotonic()
    wait_for(lambda: len(r.seen.of(0x703, t0)) >= 10, "ten heartbeats")
    n.nmt.state = "STOPPED"
    wait_for(lambda: r.seen.of(0x703)[-1][1] == b"\x04", "stopped")
    with pytest.raises(canopen.SdoCommunicationError):  # no SDO while stopped
        n.sdo.RESPONSE_TIMEOUT = 0.3
        n.sdo[0x1000].raw  # noqa: B018
    n.sdo.RESPONSE_TIMEOUT = 3.0
    n.nmt.state = "PRE-OPERATIONAL"
    wait_for(lambda: r.seen.of(0x703)[-1][1] == b"\x7f", "pre-operational")
    assert n.sdo[0x1000].raw == 0x00020192


def test_pdos_only_when_operational(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1))
    n = r.node()
    wait_for(lambda: r.drive().state is State.SWITCH_ON_DISABLED, "switch on disabled")
    t0 = time.monotonic()
    assert n.sdo[0x1000].raw  # an SDO round trip, so some time has passed
    assert r.seen.of(0x181, t0) == []
    n.nmt.state = "OPERATIONAL"
    wait_for(lambda: len(r.seen.of(0x181, t0)) >= 5, "TPDO1s")
    n.nmt.state = "PRE-OPERATIONAL"
    wait_for(lambda: r.drive().nmt_state == "PRE-OPERATIONAL", "pre-operational")
    t1 = time.monotonic()
    assert n.sdo[0x1000].raw
    assert n.sdo[0x1000].raw
    assert r.seen.of(0x181, t1 + 0.001) == []


def test_reset_node_boots_again_with_the_defaults(rig_of: Callable[..., Rig]) -> None:
    stored = {(0x6083, 0): 12345}
    r = rig_of(DriveSpec("left", 1, stored=stored))
    n = r.node()
    n.sdo[0x6083].raw = 999
    n.sdo[0x1017].raw = 50
    n.sdo[0x605A].raw = 6
    t0 = time.monotonic()
    n.nmt.send_command(0x81)
    wait_for(lambda: any(d == b"\x00" for _, d in r.seen.of(0x701, t0)), "boot-up")
    assert n.sdo[0x6083].raw == 12345  # the drive's stored parameter, not the EDS default
    assert n.sdo[0x605A].raw == 2
    assert n.sdo[0x1017].raw == 0
    t1 = time.monotonic()
    assert n.sdo[0x1000].raw and n.sdo[0x1000].raw
    assert [d for _, d in r.seen.of(0x701, t1)] == []  # no heartbeat: 0x1017 is 0 again


# ---------------------------------------------------------------- SDO and its aborts


@pytest.mark.parametrize(
    ("index", "sub", "data", "code"),
    [
        (0x2000, 0, b"\x01\x00", 0x06020000),  # object does not exist
        (0x1018, 9, b"\x01\x00\x00\x00", 0x06090011),  # sub-index does not exist
        (0x6041, 0, b"\x01\x00", 0x06010002),  # read-only
        (0x6040, 0, b"\x06\x00\x00\x00", 0x06070010),  # wrong length
        (0x6007, 0, struct.pack("<h", 4), 0x06090031),  # too high
        (0x6007, 0, struct.pack("<h", -1), 0x06090032),  # too low
        (0x6083, 0, struct.pack("<I", 0), 0x06090032),  # a zero acceleration
        (0x6060, 0, struct.pack("<b", 1), 0x06090030),  # profile position: not supported
        (0x1016, 1, struct.pack("<I", (200 << 16) | 300), 0x06090030),  # no node 200
    ],
)
def test_sdo_aborts_with_the_standard_codes(
    rig_of: Callable[..., Rig], index: int, sub: int, data: bytes, code: int
) -> None:
    r = rig_of()
    with pytest.raises(canopen.SdoAbortedError) as e:
        r.node().sdo.download(index, sub, data)
    assert e.value.code == code


def test_sdo_reads_and_writes(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.node()
    assert n.sdo[0x1008].raw == "candrive sim CiA 402 wheel drive"  # segmented
    assert n.sdo[0x6502].raw == 0x106
    assert n.sdo[0x1018][2].raw == 0x402
    n.sdo[0x6083].raw = 54321
    assert n.sdo[0x6083].raw == 54321
    for mode in (2, 3, 9, 0):
        n.sdo[0x6060].raw = mode
        assert n.sdo[0x6061].raw == mode
    assert wait_for(lambda: n.sdo[0x6041].raw & 0x4F == 0x40, "switch on disabled")


def test_an_expedited_write_without_its_size_takes_the_objects(
    rig_of: Callable[..., Rig],
) -> None:
    r = rig_of(DriveSpec("left", 1), DriveSpec("right", 2))
    del r.master[2]  # python canopen's SDO client would take the answers for its own
    raw = can.Bus(interface="virtual", channel=r.channel)
    try:
        for index in (0x607F, 0x606D):  # no such object; a U16
            data = struct.pack("<BHBI", 0x22, index, 0, 42)
            raw.send(can.Message(arbitration_id=0x602, data=data, is_extended_id=False))
        wait_for(lambda: len(r.seen.of(0x582)) == 2, "the answers")
    finally:
        raw.shutdown()
    assert [d[0] for _, d in r.seen.of(0x582)] == [0x80, 0x60]  # abort, then the download's
    assert r.drive("right").node.sdo[0x606D].raw == 42


def test_an_object_told_to_abort_aborts(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1, aborts={(0x6060, None): 0x06010002, (0x1016, 1): 0x08000022}))
    n = r.node()
    for index, sub, code in ((0x6060, 0, 0x06010002), (0x1016, 1, 0x08000022)):
        with pytest.raises(canopen.SdoAbortedError) as e:
            n.sdo.download(index, sub, b"\x03" if index == 0x6060 else b"\0\0\0\0")
        assert e.value.code == code
        with pytest.raises(canopen.SdoAbortedError):
            n.sdo.upload(index, sub)
    assert n.sdo[0x1016][0].raw == 1  # other sub-indices answer


def test_a_silent_node_never_answers(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1, silent=True), DriveSpec("right", 2))
    wait_for(lambda: r.seen.of(0x702), "the other node's boot-up")
    r.node().sdo.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(canopen.SdoCommunicationError):
        r.node().sdo[0x1000].raw  # noqa: B018
    assert r.seen.of(0x701) == [] and r.seen.of(0x581) == []
    assert r.node("right").sdo[0x1000].raw == 0x00020192


# ---------------------------------------------------------------- PDO mapping


def test_pdo_remapping_by_python_canopens_save(rig_of: Callable[..., Rig]) -> None:
    """canopen's ``PdoMap.save`` writes the sequence CiA 301 prescribes (COB-ID bit 31
    set, count 0, entries, count, bit 31 clear); the drive then sends the new layout."""
    r = rig_of()
    n = r.node()
    n.tpdo.read()
    m = n.tpdo[1]
    m.clear()
    m.add_variable(0x6041)
    m.add_variable(0x606C)
    m.add_variable(0x6061)
    m.event_timer = 5
    m.enabled = True
    m.save()
    assert n.sdo[0x1A00][0].raw == 3 and n.sdo[0x1A00][3].raw == 0x60610008
    n.sdo[0x6060].raw = 3
    n.nmt.state = "OPERATIONAL"
    t0 = time.monotonic()
    got = wait_for(lambda: r.seen.of(0x181, t0), "the remapped TPDO1")
    status, velocity, mode = struct.unpack("<Hib", got[-1][1])
    assert (status & 0x4F, velocity, mode) == (0x40, 0, 3)
    # the new COB-ID and a TPDO2 turned off
    n.tpdo[1].cob_id = 0x190
    n.tpdo[2].enabled = False
    n.nmt.state = "PRE-OPERATIONAL"
    n.tpdo.save()
    n.nmt.state = "OPERATIONAL"
    t1 = time.monotonic()
    wait_for(lambda: len(r.seen.of(0x190, t1)) >= 3, "TPDO1 under its new COB-ID")
    assert r.seen.of(0x281, t1 + 0.05) == []


def test_pdo_mapping_refusals(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.node()

    def refused(index: int, sub: int, value: int, fmt: str = "<I") -> int:
        with pytest.raises(canopen.SdoAbortedError) as e:
            n.sdo.download(index, sub, struct.pack(fmt, value))
        return int(e.value.code)

    # while TPDO1 is valid: neither the mapping nor the CAN-ID nor the inhibit time
    assert refused(0x1A00, 0, 0, "<B") == 0x06090030
    assert refused(0x1A00, 1, 0x60410010) == 0x06090030
    assert refused(0x1800, 1, 0x190) == 0x06090030
    assert refused(0x1800, 3, 10, "<H") == 0x06090030
    assert refused(0x1800, 2, 245, "<B") == 0x06090030  # a reserved transmission type
    n.sdo[0x1800][1].raw = 0x181 | 1 << 31  # not valid: now the mapping may change
    assert refused(0x1A00, 1, 0x60410010) == 0x06090030  # but not while sub 0 is not 0
    n.sdo[0x1A00][0].raw = 0
    assert refused(0x1A00, 1, 0x10000020) == 0x06040041  # device type: not mappable
    assert refused(0x1A00, 1, 0x60640010) == 0x06040041  # 16 of 32 bits
    assert refused(0x1A00, 1, 0x20000010) == 0x06020000  # no such object
    for i in range(1, 4):
        n.sdo[0x1A00][i].raw = 0x60640020
    assert refused(0x1A00, 0, 3, "<B") == 0x06040042  # 96 bits
    assert refused(0x1A00, 0, 9, "<B") == 0x06040042
    assert refused(0x1800, 1, 0x181) == 0x06090030  # valid with nothing mapped
    n.sdo[0x1A00][0].raw = 2
    n.sdo[0x1800][1].raw = 0x181
    n.sdo[0x1400][1].raw = 0x201 | 1 << 31
    n.sdo[0x1600][0].raw = 0
    assert refused(0x1600, 1, 0x60410010) == 0x06040041  # an RPDO cannot write the statusword
    n.sdo[0x1600][0].raw = 2
    n.sdo[0x1400][1].raw = 0x201
    n.nmt.state = "OPERATIONAL"
    t0 = time.monotonic()
    got = wait_for(lambda: r.seen.of(0x181, t0), "TPDO1, two positions")
    assert len(got[-1][1]) == 8


# ---------------------------------------------------------------- the CiA 402 walk


def test_walk_to_operation_enabled_and_back(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    d = r.drive()
    assert n.state == "OPERATION ENABLED" and d.state is State.OPERATION_ENABLED
    n.state = "SWITCHED ON"
    n.state = "READY TO SWITCH ON"
    n.state = "SWITCH ON DISABLED"
    assert [num for _, _, num in d.transitions] == [0, 1, 2, 3, 4, 5, 6, 7]
    n.state = "OPERATION ENABLED"
    n.controlword = 0x00  # disable voltage
    wait_for(lambda: d.state is State.SWITCH_ON_DISABLED, "switch on disabled")
    assert [num for _, _, num in d.transitions][-4:] == [2, 3, 4, 9]


@pytest.mark.slow
def test_profile_velocity_ramps_at_the_profile_acceleration(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    n.sdo[0x6083].raw = 20_000
    n.sdo[0x6084].raw = 40_000
    t0 = time.monotonic()
    at_speed(r, 10_000)
    rising = [
        (t, struct.unpack("<i", d)[0]) for t, d in r.seen.of(0x281, t0)
    ]  # TPDO2: velocity actual
    mid = [(t, v) for t, v in rising if 2_000 <= v <= 8_000]
    assert len(mid) >= 5
    slope = (mid[-1][1] - mid[0][1]) / (mid[-1][0] - mid[0][0])
    assert 0.8 * 20_000 < slope < 1.25 * 20_000, slope
    assert n.sdo[0x6041].raw & 0x0400  # target reached
    t1 = time.monotonic()
    _set_target(n, -2_000)  # down at the deceleration, through zero, up at the acceleration
    wait_for(lambda: r.drive().velocity_actual == -2_000, "the reversed target")
    seen = [struct.unpack("<i", d)[0] for _, d in r.seen.of(0x281, t1)]
    assert seen == sorted(seen, reverse=True)  # monotonic: no overshoot
    position = [struct.unpack("<Hi", d)[1] for _, d in r.seen.of(0x181, t0)]
    assert position[-1] > 1_000  # the wheel turned forwards, counts in the drive's unit


def test_velocity_mode_vl_needs_its_ramp_bits(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational(mode="VELOCITY")
    n.sdo[0x6042].raw = 3_000
    n.sdo[0x6040].raw = 0x0F  # bits 4-6 clear: no motion
    time.sleep(0.05)
    assert r.drive().demand == 0.0
    n.sdo[0x6040].raw = 0x7F
    wait_for(lambda: r.drive().velocity_actual == 3_000, "the vl target")
    assert n.sdo[0x6044].raw == 3_000 and n.sdo[0x6043].raw == 3_000


@pytest.mark.slow
def test_quick_stop_then_switch_on_disabled(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    d = r.drive()
    at_speed(r, 30_000)
    t0 = time.monotonic()
    n.state = "QUICK STOP ACTIVE"  # canopen's transition 11: controlword 0x02
    wait_for(lambda: d.state is State.SWITCH_ON_DISABLED, "switch on disabled (option 2)")
    assert [s for _, s, _ in d.transitions][-2:] == [
        State.QUICK_STOP_ACTIVE,
        State.SWITCH_ON_DISABLED,
    ]
    qs = [(t, struct.unpack("<Hi", x)[0]) for t, x in r.seen.of(0x181, t0)]
    assert any(sw & 0x6F == 0x07 for _, sw in qs)  # Quick stop active was reported
    # the stop took about 30000 / 200000 s at the quick stop deceleration
    qs_t = next(t for t, s, _ in d.transitions if s is State.QUICK_STOP_ACTIVE)
    stop_t = next(t for t, s, _ in d.transitions if s is State.SWITCH_ON_DISABLED and t > qs_t)
    assert 0.1 < stop_t - qs_t < 2.0


def test_quick_stop_option_6_stays_and_enable_operation_returns(
    rig_of: Callable[..., Rig],
) -> None:
    r = rig_of()
    n = r.node()
    n.sdo[0x605A].raw = 6
    n = r.operational()
    d = r.drive()
    at_speed(r, 5_000)
    n.state = "QUICK STOP ACTIVE"
    wait_for(lambda: d.demand == 0.0 and d.velocity_actual == 0, "standstill")
    assert d.state is State.QUICK_STOP_ACTIVE
    wait_for(lambda: n.statusword & 0x0400, "target reached: standing in quick stop")
    n.state = "OPERATION ENABLED"  # transition 16
    assert d.transitions[-1][1:] == (State.OPERATION_ENABLED, 16)
    wait_for(lambda: d.velocity_actual == 5_000, "moving again")


def test_halt_bit_stops_without_leaving_operation_enabled(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    at_speed(r, 5_000)
    n.controlword = 0x010F
    wait_for(lambda: r.drive().velocity_actual == 0, "halted")
    assert r.drive().state is State.OPERATION_ENABLED


# ---------------------------------------------------------------- faults


def test_fault_emcy_and_fault_reset(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    d = r.drive()
    at_speed(r, 20_000)
    r.sim.inject("left", Fault(0x2310))
    e = emcy_seen(n, 0x2310)
    assert e.register == 0x03 and "Current" in str(e)
    wait_for(lambda: d.state is State.FAULT, "fault")
    states = [s for _, s, _ in d.transitions][-2:]
    assert states == [State.FAULT_REACTION_ACTIVE, State.FAULT]
    assert d.velocity_actual == 0
    assert n.sdo[0x603F].raw == 0x2310 and n.sdo[0x1001].raw == 0x03
    n.sdo[0x6040].raw = 0x0F  # no command takes it out but the reset
    assert d.state is State.FAULT
    n.sdo[0x6040].raw = 0x00
    n.sdo[0x6040].raw = 0x80  # rising edge of bit 7
    wait_for(lambda: d.state is State.SWITCH_ON_DISABLED, "switch on disabled")
    assert emcy_seen(n, 0x0000).register == 0
    assert n.sdo[0x603F].raw == 0 and n.sdo[0x1001].raw == 0
    assert n.emcy.active == []
    n.state = "OPERATION ENABLED"


@pytest.mark.slow
def test_a_drive_that_starts_in_fault(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1, start_fault=0x5530))
    n = r.node()
    d = r.drive()
    wait_for(lambda: d.state is State.FAULT, "fault at start")
    assert n.sdo[0x603F].raw == 0x5530
    assert any(code == 0x5530 for _, code, _ in d.emcys)
    n.nmt.state = "OPERATIONAL"
    n.setup_402_state_machine()
    wait_for(lambda: n.statusword, "a TPDO1 in canopen's node")
    n.reset_from_fault()  # canopen: 0x00, then 0x80, then the walk
    assert d.state is State.OPERATION_ENABLED


def test_a_drive_that_starts_in_quick_stop_active(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1, start_quick_stop=True))
    n = r.node()
    d = r.drive()
    wait_for(lambda: d.state is State.QUICK_STOP_ACTIVE, "quick stop active at start")
    assert n.sdo[0x605A].raw == 6
    n.sdo[0x6040].raw = 0x0F
    wait_for(lambda: d.state is State.OPERATION_ENABLED, "enable operation: transition 16")


@pytest.mark.slow
def test_power_loss_then_boot_up_with_defaults(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1, counter_start=1000))
    n = r.operational()
    d = r.drive()
    n.sdo[0x1017].raw = 20
    _set_target(n, 10_000)
    wait_for(lambda: d.position_actual > 3_000, "some counts")
    r.sim.inject("left", PowerLoss(0.5))
    wait_for(lambda: not d.powered, "power off")
    t_off = time.monotonic()
    wait_for(lambda: d.powered, "power back")
    t_on = time.monotonic()
    wait_for(lambda: [x for _, x in r.seen.of(0x701, t_off) if x == b"\x00"], "boot-up")
    # silent while unpowered (a frame may be in flight at the cut)
    assert [t for t, _ in r.seen.of(0x701, t_off + 0.05) if t < t_on - 0.05] == []
    assert [t for t, _ in r.seen.of(0x181, t_off + 0.05) if t < t_on - 0.05] == []
    assert d.nmt_state == "PRE-OPERATIONAL"
    wait_for(lambda: d.state is State.SWITCH_ON_DISABLED, "switch on disabled")
    assert n.sdo[0x1017].raw == 0 and n.sdo[0x6060].raw == 0
    assert d.position_actual == 1000  # an incremental encoder starts over


@pytest.mark.slow
def test_safe_torque_off(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    d = r.drive()
    at_speed(r, 5_000)
    r.sim.inject("left", SafeTorqueOff(0.5))
    assert emcy_seen(n, EMCY_STO).register == 0x01
    wait_for(lambda: d.state is State.SWITCH_ON_DISABLED, "switch on disabled")
    assert d.demand == 0.0
    assert n.sdo[0x603F].raw == EMCY_STO
    n.sdo[0x6040].raw = 0x06  # refused while the input is low
    assert d.state is State.SWITCH_ON_DISABLED
    emcy_seen(n, 0x0000)  # the input is back
    n.state = "OPERATION ENABLED"


def test_warning_sets_bit_7_and_its_emcy(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.operational()
    r.sim.inject("left", DriveWarning(0x4210, 0.3))
    emcy_seen(n, 0x4210)
    assert wait_for(lambda: n.sdo[0x6041].raw & 0x80, "warning bit")
    emcy_seen(n, 0x0000)
    assert not n.sdo[0x6041].raw & 0x80
    assert r.drive().state is State.OPERATION_ENABLED


@pytest.mark.slow
def test_heartbeat_stop_and_hang(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1), DriveSpec("right", 2))
    for w in ("left", "right"):
        r.node(w).sdo[0x1017].raw = 20
        r.node(w).nmt.state = "OPERATIONAL"
    r.sim.inject("left", HeartbeatStop())
    r.sim.inject("right", Hang())
    wait_for(lambda: r.drive("left").heartbeat_stopped and r.drive("right").hung, "injected")
    t0 = time.monotonic()
    wait_for(lambda: len(r.seen.of(0x181, t0)) >= 10, "the left drive's TPDO1s")
    assert r.seen.of(0x701, t0 + 0.05) == []
    assert r.seen.of(0x702, t0 + 0.05) == [] and r.seen.of(0x182, t0 + 0.05) == []
    r.node("left").sdo[0x1017].raw = 20  # does not bring it back
    assert r.node("left").sdo[0x1000].raw
    r.node("right").sdo.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(canopen.SdoCommunicationError):
        r.node("right").sdo[0x1000].raw  # noqa: B018


# ---------------------------------------------------------------- the consumer heartbeat


@pytest.mark.slow
@pytest.mark.parametrize(
    ("option", "final"),
    [
        (1, State.FAULT),
        (2, State.SWITCH_ON_DISABLED),
        (3, State.SWITCH_ON_DISABLED),  # quick stop, then (option 2) switch on disabled
    ],
)
def test_the_drive_stops_by_itself_when_the_masters_heartbeat_stops(
    rig_of: Callable[..., Rig], option: int, final: State
) -> None:
    r = rig_of()
    n = r.node()
    n.sdo[0x6007].raw = option
    n.sdo[0x1016][1].raw = (MASTER << 16) | 100
    time.sleep(0.15)  # no heartbeat yet: CiA 301 starts monitoring with the first
    r.operational()
    assert r.drive().state is State.OPERATION_ENABLED
    r.master_heartbeat(0.02)
    _set_target(n, 20_000)
    d = r.drive()
    wait_for(lambda: d.velocity_actual == 20_000, "speed")
    r.stop_master_heartbeat()
    t_stop = time.monotonic()
    assert emcy_seen(n, EMCY_HEARTBEAT).register & 0x10
    wait_for(lambda: d.state is final and d.velocity_actual == 0, f"{final.label}")
    lost = next(t for t, code, _ in d.emcys if code == EMCY_HEARTBEAT)
    assert 0.09 < lost - t_stop + 0.02 < 5.0  # 100 ms after the last heartbeat
    if option == 3:
        assert State.QUICK_STOP_ACTIVE in [s for _, s, _ in d.transitions]
    if option != 1:  # the heartbeat back: the communication error is reset
        r.master_heartbeat(0.02)
        emcy_seen(n, 0x0000)


def test_the_consumer_writes_are_checked(rig_of: Callable[..., Rig]) -> None:
    r = rig_of()
    n = r.node()
    n.sdo[0x1016][1].raw = (MASTER << 16) | 50
    assert n.sdo[0x1016][1].raw == (MASTER << 16) | 50
    n.sdo[0x1016][1].raw = 0  # off
    r.master_heartbeat(0.02)
    time.sleep(0.1)
    r.stop_master_heartbeat()
    time.sleep(0.2)
    assert not any(code == EMCY_HEARTBEAT for _, code, _ in r.drive().emcys)


# ---------------------------------------------------------------- SYNC


def test_sync_driven_tpdos_and_rpdos_with_transmission_type_1(
    rig_of: Callable[..., Rig],
) -> None:
    r = rig_of()
    n = r.node()
    n.tpdo.read()
    n.rpdo.read()
    for m in (n.tpdo[1], n.tpdo[2], n.rpdo[1]):
        m.trans_type = 1
        m.save()
    n.sdo[0x6060].raw = 9
    n.nmt.state = "OPERATIONAL"
    d = r.drive()
    for cw in (0x06, 0x07, 0x0F):  # by SDO: the statusword's TPDO waits for a SYNC
        n.sdo[0x6040].raw = cw
    assert d.state is State.OPERATION_ENABLED
    t0 = time.monotonic()
    time.sleep(0.1)
    assert r.seen.of(0x181, t0) == []  # no SYNC, no TPDO
    for i in range(1, 6):
        r.master.sync.transmit()
        wait_for(lambda i=i: len(r.seen.of(0x181, t0)) == i, f"TPDO1 #{i}")
    assert len(r.seen.of(0x281, t0)) == 5
    # a synchronous RPDO takes effect at the next SYNC; csv takes its target there too
    n.rpdo[1][0x6040].raw = 0x0F
    _set_target(n, 7_000)
    time.sleep(0.1)
    assert d.demand == 0.0
    r.master.sync.transmit()
    wait_for(lambda: d.demand == 7_000, "the target at the SYNC")


@pytest.mark.slow
def test_sync_at_10_ms_gives_a_tpdo_per_sync(rig_of: Callable[..., Rig]) -> None:
    r = rig_of(DriveSpec("left", 1), DriveSpec("right", 2))
    for w in ("left", "right"):
        n = r.node(w)
        n.tpdo.read()
        n.tpdo[1].trans_type = 1
        n.tpdo[1].save()
        n.nmt.state = "OPERATIONAL"
    t0 = time.monotonic()
    producer = can.Bus(interface="virtual", channel=r.channel)  # seen by the master's listener
    try:
        task = producer.send_periodic(can.Message(arbitration_id=0x80, data=b""), 0.01)
        wait_for(lambda: len(r.seen.of(0x80, t0)) >= 50, "50 SYNCs")
        task.stop()
    finally:
        producer.shutdown()
    time.sleep(0.1)
    syncs = len(r.seen.of(0x80, t0))
    for cob in (0x181, 0x182):
        assert abs(len(r.seen.of(cob, t0)) - syncs) <= 1


# ---------------------------------------------------------------- without python canopen's master


def test_scheduled_injections_and_the_ideal_wheels() -> None:
    """The loop alone, on a simulated clock: no bus traffic but its own."""
    now = [100.0]
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        specs = [DriveSpec("left", 1), DriveSpec("right", 2)]
        sim = DriveBus(
            bus,
            specs,
            schedule=[Scheduled(0.5, "right", Fault(0x3210))],
            clock=lambda: now[0],
        )
        sim.start()
        for _ in range(100):
            now[0] += 0.01
            sim.poll(0.0)
        right, left = sim.drives["right"], sim.drives["left"]
        assert right.state is State.FAULT and left.state is State.SWITCH_ON_DISABLED
        t_fault = next(t for t, code, _ in right.emcys if code == 0x3210)
        assert t_fault == pytest.approx(100.5, abs=0.011)
        wheels = IdealWheels(["a"], counts_per_unit=2.0)
        wheels.advance(0.0, {"a": 10.0})
        wheels.advance(1.5, {"a": 0.0})
        assert wheels.position("a") == 30.0 and wheels.velocity("a") == 0.0
        with pytest.raises(ValueError, match="own wheel"):
            DriveBus(bus, [DriveSpec("a", 1), replace(DriveSpec("a", 2))])
        with pytest.raises(ValueError, match="no drive for wheel"):
            DriveBus(bus, specs, schedule=[Scheduled(1.0, "middle", Fault(1))])
        sim.close()
    finally:
        bus.shutdown()


def test_running_reraises_an_error_of_the_loop() -> None:
    bus = can.Bus(interface="virtual", channel=f"cia402-{uuid.uuid4().hex}")
    try:
        sim = DriveBus(bus, [DriveSpec("left", 1)])
        boom = threading.Event()

        def fail(now: float) -> None:
            boom.set()
            raise RuntimeError("boom")

        with pytest.raises(RuntimeError, match="boom"), sim.running():
            sim.call(fail)
            wait_for(boom.is_set, "the call")
            time.sleep(0.05)
    finally:
        bus.shutdown()


def test_a_starved_simulator_judges_the_masters_heartbeat_by_the_frames_that_came() -> None:
    """The heartbeat consumer runs after the round's frames: a simulator that did not
    poll for a second (a starved process) but has the master's heartbeats queued sees
    no loss; a second without heartbeats is one (EMCY 0x8130)."""
    now = [0.0]
    channel = f"cia402-{uuid.uuid4().hex}"
    bus = can.Bus(interface="virtual", channel=channel)
    master = can.Bus(interface="virtual", channel=channel)
    try:
        sim = DriveBus(bus, [DriveSpec("left", 1, stored=QUICK)], clock=lambda: now[0])
        d = sim.drives["left"]

        def at(t: float) -> None:
            now[0] = t
            sim.poll(0.0)

        def beat() -> None:
            master.send(
                can.Message(arbitration_id=0x700 + MASTER, data=[0x05], is_extended_id=False)
            )

        at(0.0)
        at(1.0)  # past the boot's initialisation
        consumer = struct.pack("<BHBI", 0x23, 0x1016, 1, (MASTER << 16) | 100)
        master.send(can.Message(arbitration_id=0x601, data=consumer, is_extended_id=False))
        at(1.01)
        beat()
        at(1.02)  # monitoring starts with the first heartbeat
        for _ in range(10):
            beat()  # queued while the simulator is starved
        at(2.0)
        assert [c for _, c, _ in d.emcys if c == EMCY_HEARTBEAT] == []
        at(2.2)  # no heartbeat since 2.0
        assert [c for _, c, _ in d.emcys if c == EMCY_HEARTBEAT] == [EMCY_HEARTBEAT]
    finally:
        master.shutdown()
        bus.shutdown()
