"""A config's drives as devices: the profile's messages, roles and machines, assembled.

:func:`device_parts` turns ``drive.*`` and the robot kind's wheels into
:class:`DeviceParts`, by the profile's builder in :data:`PROFILES`: the drives' position
messages and the roles on them (what the codec decodes and the monitor shows), the IDs
of the drives' other frames (the ``device`` class) and of candrive's own frames to them
(``own_output``), and the machines the drive core runs, one per drive (CiA 402:
:class:`~candrive.devices.cia402_node.Cia402Node`, from one
:class:`~candrive.devices.cia402_node.NodeSettings` per drive; ODrive:
:class:`~candrive.devices.odrive_node.OdriveNode`).  Pure.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

from candrive.codec.feedback import FeedbackDecoder
from candrive.codec.layout import RawValue
from candrive.codec.rolemap import Role
from candrive.config import Config, RoleSpec
from candrive.devices import canopen as co
from candrive.devices import cia402 as ds
from candrive.devices.cia402_node import Cia402Node, NodeSettings
from candrive.devices.cia402_pdo import Cia402Pdos, WheelPdos, feedback_roles, pdo_message
from candrive.devices.events import DeviceEvent, Health
from candrive.errors import ConfigError
from candrive.frames import OutFrame
from candrive.kinds.parts import Wheel
from candrive.numerics import clamp_command

if TYPE_CHECKING:
    from candrive.devices.feedback import WheelFeedback
    from candrive.devices.odrive import Firmware
    from candrive.devices.odrive_node import AxisSettings

__all__ = [
    "PROFILES",
    "DeviceParts",
    "DeviceTargets",
    "device_parts",
    "feedback_cycle_s",
    "reserved_ids",
]


class DeviceNode(Protocol):
    """One drive's machine, as the drive core's device supervision drives it, whatever
    the profile (:class:`~candrive.devices.cia402_node.Cia402Node`)."""

    wheel: str
    who: str  # ``left drive (node 1)``, as log lines name it
    events: list[DeviceEvent]  # what happened since the core last drained them

    @property
    def health(self) -> Health: ...

    @property
    def warning(self) -> bool: ...

    @property
    def stopped(self) -> bool: ...

    @property
    def where(self) -> str: ...

    def frame(self, function: str, data: bytes | bytearray, t: float) -> None: ...

    def status(self, value: int, t: float) -> None: ...

    def tick(self, t: float) -> list[tuple[int, bytes]]: ...

    def command(self, v_mps: float | None) -> list[OutFrame]: ...

    def zero_frames(self) -> list[OutFrame]: ...

    def start(self, t: float) -> None: ...

    def quick_stop(self, t: float) -> None: ...

    def clear(self, t: float) -> None: ...

    def stop(self, t: float) -> None: ...


class EventSource(Protocol):
    """Replay's passive reading of the drives' frames (:mod:`candrive.devices.watch`)."""

    def frame(self, ident: int, data: bytes | bytearray, t_us: int) -> None: ...

    def statuswords(self, message: Any, statusword: Any, t_us: Any) -> None: ...

    def as_json(self) -> list[dict[str, object]]: ...

    @property
    def more(self) -> int: ...


@dataclass(frozen=True, slots=True)
class DeviceParts:
    """See the module docstring."""

    profile: str
    decoder: FeedbackDecoder
    roles: Mapping[str, Role]
    rx_ids: frozenset[int]  # the drives' frames that are not feedback: class ``device``
    tx_ids: Mapping[int, str]  # candrive's own frames to the drives, by name
    reserved: Mapping[int, str]  # IDs a host message must not use, with what they are
    sync_s: float  # > 0: candrive sends SYNC at this period
    heartbeat: tuple[tuple[int, bytes], float] | None  # candrive's (frame, period)
    cycle_s: float  # the drives' feedback cycle
    commands: Mapping[str, str]  # wheel → its side's command role
    max_mps: float  # the largest speed the drives' target carries
    nodes: Callable[[], list[DeviceNode]]  # one machine per wheel, in side order
    route: Callable[[int], tuple[int, str] | None]  # ID → (its node's index, function)
    watch: Callable[[], EventSource]  # replay's reading of the drives' frames
    settings: tuple[NodeSettings, ...] = ()  # cia402: per drive, what check lists
    # what ``check`` says of the drives (None: the CiA 402 listing, commands/check.py's)
    describe: Callable[[], list[str]] | None = None
    # why a host message may not use a reserved ID (the config error's last words)
    reserved_why: str = (
        "with CANopen drives, candrive's own messages need IDs outside their pre-defined "
        "connection set (dbc/candrive-canopen-host.dbc has such IDs)"
    )

    def targets(self) -> DeviceTargets:
        return DeviceTargets(self.max_mps)


class DeviceTargets:
    """A drivetrain's command encoder for drives that are devices: each side's speed in
    m/s, within the robot's limit and what the drives' target objects carry (the one
    clamp rule, :func:`~candrive.numerics.clamp_command`); the drive core turns it
    into each drive's target."""

    def __init__(self, max_mps: float) -> None:
        self.max_mps = max_mps

    def raw_for(self, role: str, value: float, limit: float | None = None) -> tuple[RawValue, bool]:
        return clamp_command(value, limit, -self.max_mps, self.max_mps)


def feedback_cycle_s(cfg: Config) -> float:
    """The drives' TPDO cycle: ``drive.sync_s`` with SYNC, else
    ``control.feedback_cycle_s``, else the control period (the TPDO event timer)."""
    d = cfg.drive
    if d.sync_s > 0:
        return d.sync_s
    if cfg.control.feedback_cycle_s is not None:
        return cfg.control.feedback_cycle_s
    return 1.0 / cfg.control.command_rate_hz


def reserved_ids(nodes: list[int], master_node: int) -> dict[int, str]:
    """Every 11-bit ID candrive's CANopen network uses or its drives may use (the
    pre-defined connection set of each node, NMT, SYNC, TIME, candrive's heartbeat),
    with what it is: a host message on one of them would be read by a drive."""
    out = {co.NMT_ID: "NMT", co.SYNC_ID: "SYNC", 0x100: "TIME"}
    for n in nodes:
        for fn in (
            "emcy",
            "tpdo1",
            "tpdo2",
            "tpdo3",
            "tpdo4",
            "rpdo1",
            "rpdo2",
            "rpdo3",
            "rpdo4",
            "sdo_tx",
            "sdo_rx",
            "heartbeat",
        ):
            out[co.cob(fn, n)] = f"{fn.upper().replace('_', ' ')} of node {n}"
    out[co.cob("heartbeat", master_node)] = f"candrive's heartbeat (node {master_node})"
    return out


def device_parts(cfg: Config, wheels: tuple[Wheel, ...]) -> DeviceParts:
    """The parts of the config's ``drive.profile`` for a kind's wheels."""
    build = PROFILES.get(cfg.drive.profile)
    if build is None:
        raise ConfigError(
            f"drive.profile {cfg.drive.profile} is not available in this build",
            file=cfg.path,
            where="drive.profile",
        )
    return build(cfg, wheels)


def _one_per_side(cfg: Config, wheels: tuple[Wheel, ...], drives: str, page: str) -> None:
    """candrive pairs one position per side: a kind with two wheels per side (each its own
    drive) is refused."""
    by_side: dict[int, list[Wheel]] = {}
    for w in wheels:
        by_side.setdefault(w.side, []).append(w)
    if any(len(ws) > 1 for ws in by_side.values()):
        raise ConfigError(
            f"robot.kind {cfg.kind} drives {len(wheels)} wheels, two per side; candrive "
            f"pairs one position per side, so {drives} need one drive per side here "
            f'({page}, "Limits")',
            file=cfg.path,
            where="drive.profile",
        )


def _cia402_parts(cfg: Config, wheels: tuple[Wheel, ...]) -> DeviceParts:
    """The parts of ``drive.profile: cia402`` for a kind's wheels."""
    d = cfg.drive
    _one_per_side(cfg, wheels, "CiA 402 drives", "docs/cia402.md")
    cycle_s = feedback_cycle_s(cfg)
    cycle_ms = max(1, round(cycle_s * 1000))
    mode = ds.MODES[d.mode]
    sync = d.sync_s > 0
    pdo_wheels: list[WheelPdos] = []
    settings: list[NodeSettings] = []
    for w in sorted(wheels, key=lambda w: w.side):
        node = d.nodes[w.name]
        layouts = {p.name: p for p in ds.pdo_layouts(node, mode, sync, cycle_ms)}
        tpdo1 = pdo_message(layouts["tpdo1"], w.name, cycle_ms, cfg.can.node)
        rpdo1 = pdo_message(layouts["rpdo1"], w.name, None, cfg.can.node)
        sign = -1 if w.name in d.reversed else 1
        pdo_wheels.append(WheelPdos(w.name, w.side, tpdo1, rpdo1, sign))
        settings.append(
            NodeSettings(
                wheel=w.name,
                node=node,
                heartbeat_s=d.heartbeat_s,
                heartbeat_timeout_s=d.heartbeat_timeout_s,
                master_node=d.master_node,
                master_timeout_s=d.master_timeout_s,
                on_master_loss=ds.ON_MASTER_LOSS[d.on_master_loss],
                mode=mode,
                sync=sync,
                event_timer_ms=cycle_ms,
                configure_pdos=d.pdo == "configure",
                sdo_timeout_s=d.sdo_timeout_s,
                bringup_timeout_s=d.bringup_timeout_s,
            )
        )
    pdos = Cia402Pdos(pdo_wheels, d.velocity_unit_mps)
    roles = feedback_roles(
        pdo_wheels,
        {w.name: w.counter_role for w in wheels},
        {w.name: w.command_role for w in wheels},
        d.velocity_unit_mps,
    )
    nodes = [s.node for s in settings]
    index = {n: i for i, n in enumerate(nodes)}
    rx = frozenset(co.cob(fn, n) for n in nodes for fn in ("emcy", "tpdo2", "sdo_tx", "heartbeat"))
    reserved = reserved_ids(nodes, d.master_node)
    tx = {co.NMT_ID, co.cob("heartbeat", d.master_node)} | ({co.SYNC_ID} if sync else set())
    tx |= {co.cob(fn, n) for n in nodes for fn in ("rpdo1", "sdo_rx")}
    frozen = tuple(settings)

    def route(ident: int) -> tuple[int, str] | None:
        fn = co.function_of(ident)
        if fn is None or fn[1] not in index:
            return None
        return index[fn[1]], fn[0]

    def make_nodes() -> list[DeviceNode]:
        return [Cia402Node(st, pw, pdos) for st, pw in zip(frozen, pdo_wheels, strict=True)]

    def make_watch() -> EventSource:
        from candrive.devices.watch import DeviceWatch

        return DeviceWatch(frozen)

    return DeviceParts(
        profile=d.profile,
        decoder=pdos,
        roles=roles,
        rx_ids=rx,
        tx_ids={i: reserved.get(i, f"0x{i:03X}") for i in tx},
        reserved=reserved,
        sync_s=d.sync_s,
        heartbeat=(co.heartbeat_frame(d.master_node, co.NmtState.OPERATIONAL), d.heartbeat_s),
        cycle_s=cycle_s,
        commands={w.name: w.command_role for w in wheels},
        max_mps=pdos.speed_range_mps(),
        nodes=make_nodes,
        route=route,
        watch=make_watch,
        settings=frozen,
    )


ODRIVE_CYCLE_S = 0.01  # an axis' encoder message, unless control.feedback_cycle_s says


def _wrap(label: str, text: str, column: int = 9) -> list[str]:
    """``text`` as ``check``'s lines beside a label (``column`` wide, on the first)."""
    import textwrap

    return textwrap.wrap(
        text, 100, initial_indent=f"{label:<{column}}", subsequent_indent=" " * column
    )


def _odrive_parts(cfg: Config, wheels: tuple[Wheel, ...]) -> DeviceParts:
    """The parts of ``drive.profile: odrive`` for a kind's wheels: one axis per wheel."""
    from candrive.devices import odrive as od
    from candrive.devices.feedback import WheelFeedbackDecoder
    from candrive.devices.odrive_node import OdriveNode

    d = cfg.drive
    _one_per_side(cfg, wheels, "ODrive axes", "docs/odrive.md")
    assert d.firmware is not None  # the loader requires it for odrive
    fw = od.firmware_of(d.firmware)
    cycle_s = cfg.control.feedback_cycle_s or ODRIVE_CYCLE_S
    cycle_ms = max(1, round(cycle_s * 1000))
    unit = d.velocity_unit_mps
    per_turn = unit / cfg.robot.meters_per_count  # counts of one turn
    position = od.POSITION_SIGNAL[fw.feedback]
    feeds, frozen, roles = _odrive_axes(cfg, fw, wheels, cycle_ms)
    nodes = [s.node for s in frozen]
    index = {n: i for i, n in enumerate(nodes)}
    own: dict[int, str] = {int(c): _CANSIMPLE_NAMES[c] for c in od.OWN_COMMANDS}
    rx = frozenset(od.frame_id(n, c) for n in nodes for c in fw.axis_messages if c != fw.feedback)
    tx = {od.frame_id(n, c): f"{name} to node {n}" for n in nodes for c, name in own.items()}
    reserved: dict[int, str] = {}
    for n in nodes:
        for c in range(1 << od.CMD_BITS):
            name = fw.axis_messages.get(c) or own.get(c) or f"command 0x{c:02X}"
            reserved[od.frame_id(n, c)] = f"ODrive node {n}'s {name}"
    if fw.counts:
        feedback_note = (
            f"{position} ({fw.axis_messages[fw.feedback]}) 32-bit signed counts: increments "
            "wrap modulo 2^32"
        )
    else:
        turns = od.float32_travel_turns(per_turn)
        feedback_note = (
            f"{position} float32 turns × {per_turn:g} counts/turn, rounded (exact to "
            f"±{turns:g} turns: {turns * unit:g} m)"
        )
    decoder = WheelFeedbackDecoder(
        feeds,
        f"one {fw.axis_messages[fw.feedback]} per axis, paired as docs/protocol.md says",
        [feedback_note],
    )

    def route(ident: int) -> tuple[int, str] | None:
        node, cmd = od.command_of(ident)
        name = fw.axis_messages.get(cmd)
        if node not in index or name is None:
            return None
        return index[node], name

    def make_nodes() -> list[DeviceNode]:
        return [OdriveNode(s) for s in frozen]

    def make_watch() -> EventSource:
        from candrive.devices.watch import OdriveWatch

        return OdriveWatch(frozen)

    def describe() -> list[str]:
        return _odrive_describe(cfg, fw, frozen, position, cycle_ms)

    return DeviceParts(
        profile=d.profile,
        decoder=decoder,
        roles=roles,
        rx_ids=rx,
        tx_ids=tx,
        reserved=reserved,
        sync_s=0.0,
        heartbeat=None,
        cycle_s=cycle_s,
        commands={w.name: w.command_role for w in wheels},
        max_mps=od.FLOAT32_MAX * unit,
        nodes=make_nodes,
        route=route,
        watch=make_watch,
        describe=describe,
        reserved_why=(
            "an ODrive axis takes or sends every ID of its node (node << 5 | command, 32 "
            "IDs): give candrive's own messages other IDs, or the axes other node IDs "
            '(docs/odrive.md, "Node IDs")'
        ),
    )


def _odrive_axes(
    cfg: Config, fw: Firmware, wheels: tuple[Wheel, ...], cycle_ms: int
) -> tuple[list[WheelFeedback], tuple[AxisSettings, ...], dict[str, Role]]:
    """Each wheel's ODrive axis: its feedback, its settings and its two roles (the
    position it reports, the velocity candrive sets), left to right."""
    from candrive.devices import odrive as od
    from candrive.devices.feedback import WheelFeedback
    from candrive.devices.odrive_node import AxisSettings

    d = cfg.drive
    unit = d.velocity_unit_mps
    per_turn = unit / cfg.robot.meters_per_count  # counts of one turn
    position = od.POSITION_SIGNAL[fw.feedback]
    feeds: list[WheelFeedback] = []
    settings: list[AxisSettings] = []
    roles: dict[str, Role] = {}
    for w in sorted(wheels, key=lambda w: w.side):
        node = d.nodes[w.name]
        sign = -1 if w.name in d.reversed else 1
        msg = od.feedback_message(fw, node, w.name, cycle_ms, cfg.can.node)
        feeds.append(
            WheelFeedback(
                w.name, w.side, msg, position, sign, counts_per_unit=None if fw.counts else per_turn
            )
        )
        settings.append(
            AxisSettings(
                wheel=w.name,
                node=node,
                firmware=fw,
                sign=sign,
                velocity_unit_mps=unit,
                heartbeat_s=d.heartbeat_s,
                heartbeat_timeout_s=d.heartbeat_timeout_s,
                bringup_timeout_s=d.bringup_timeout_s,
            )
        )
        if w.counter_role not in roles:
            sig = msg.signal(position)
            # a position in turns: physical (turns) = counts / counts-per-turn
            spec = (
                RoleSpec(msg.name, position)
                if fw.counts
                else RoleSpec(msg.name, position, scale=1 / per_turn, mapped=True)
            )
            roles[w.counter_role] = Role(w.counter_role, spec, msg, sig, "rx")
        if w.command_role not in roles:
            vel = od.input_vel_message(node, w.name, cfg.can.node)
            spec = RoleSpec(vel.name, "Input_Vel", scale=sign / unit, mapped=True)
            roles[w.command_role] = Role(w.command_role, spec, vel, vel.signals[0], "tx")
    return feeds, tuple(settings), roles


def _odrive_describe(
    cfg: Config, fw: Firmware, frozen: tuple[AxisSettings, ...], position: str, cycle_ms: int
) -> list[str]:
    """``check``'s lines for ODrive axes of firmware ``fw`` (docs/odrive.md)."""
    from candrive.devices import odrive as od
    from candrive.devices.odrive_node import STOP_ZERO_TICKS

    d = cfg.drive
    unit = d.velocity_unit_mps
    per_turn = unit / cfg.robot.meters_per_count
    own: dict[int, str] = {int(c): _CANSIMPLE_NAMES[c] for c in od.OWN_COMMANDS}
    feed = fw.axis_messages[fw.feedback]
    out = _wrap(
        "drives",
        f"ODrive CANSimple, firmware {fw.name} ({fw.versions}: {fw.boards}); velocity "
        "control, input passthrough",
    )
    out += _wrap(
        "",
        f"position from {feed} every {cycle_ms} ms (<axis>.config.can.{fw.feedback_rate_key} "
        f"on the ODrive; control.feedback_cycle_s)",
    )
    if not fw.counts:
        turns = od.float32_travel_turns(per_turn)
        out += _wrap(
            "",
            f"{position} is a float32 in turns, converted to counts: float32 resolves one "
            f"count ({per_turn:g} per turn) up to ±{turns:g} turns from the axis' zero "
            f"(its position at power-up, or its absolute encoder's zero), {turns * unit:g} m "
            "of one wheel's travel; beyond, a step is 2 counts, then 4 …",
        )
    out += _wrap(
        "",
        f"velocity unit {unit:g} m per turn (drive.velocity_unit_mps): {per_turn:g} counts "
        "per turn at robot.meters_per_count",
    )
    if abs(per_turn - round(per_turn)) > 1e-6 * per_turn:
        out += _wrap(
            "",
            f"note: {per_turn:g} counts per turn is not a whole number: an encoder has "
            "whole counts per turn (<axis>.encoder.config.cpr, or the gear ratio): "
            "drive.velocity_unit_mps or robot.meters_per_count is off",
        )
    out += _wrap(
        "",
        f"heartbeats expected every {d.heartbeat_s * 1e3:g} ms (<axis>.config.can."
        f"{fw.heartbeat_rate_key}); an axis silent {d.heartbeat_timeout_s:g} s is lost",
    )
    out += _wrap(
        "",
        "candrive has no heartbeat an ODrive watches: an axis stops by itself when "
        "candrive goes silent only with its watchdog set (<axis>.config.enable_watchdog, "
        "watchdog_timeout), which every Set_Input_Vel feeds",
    )
    for s in frozen:
        n = s.node
        rev = ", reversed (counts and commands negated)" if s.wheel in d.reversed else ""
        out.append("")
        out.append(f"{s.who}{rev}")
        heard = [f"{feed} 0x{od.frame_id(n, fw.feedback):03X} (feedback)"] + [
            f"{name} 0x{od.frame_id(n, c):03X}"
            for c, name in sorted(fw.axis_messages.items())
            if c != fw.feedback
        ]
        out += _wrap("  from", ", ".join(heard), 12)
        out += _wrap(
            "  bring-up",
            f"{own[od.Cmd.CLEAR_ERRORS]} 0x{od.frame_id(n, od.Cmd.CLEAR_ERRORS):03X}, "
            f"{own[od.Cmd.SET_CONTROLLER_MODE]} "
            f"0x{od.frame_id(n, od.Cmd.SET_CONTROLLER_MODE):03X} (velocity control, "
            f"passthrough), {own[od.Cmd.SET_AXIS_STATE]} "
            f"0x{od.frame_id(n, od.Cmd.SET_AXIS_STATE):03X} (closed-loop control)",
            12,
        )
        out += _wrap(
            "  running",
            f"{own[od.Cmd.SET_INPUT_VEL]} 0x{od.frame_id(n, od.Cmd.SET_INPUT_VEL):03X} "
            f"every tick; stop: velocity 0 for {STOP_ZERO_TICKS} ticks, then "
            f"{own[od.Cmd.SET_AXIS_STATE]} idle",
            12,
        )
    return out


# the CANSimple names of the commands candrive sends
_CANSIMPLE_NAMES = {
    0x07: "Set_Axis_State",
    0x0B: "Set_Controller_Mode",
    0x0D: "Set_Input_Vel",
    0x18: "Clear_Errors",
}

PROFILES: Mapping[str, Callable[[Config, tuple[Wheel, ...]], DeviceParts]] = {
    "cia402": _cia402_parts,
    "odrive": _odrive_parts,
}
