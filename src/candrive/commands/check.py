"""``candrive check``: validate the config and DBC, print the role map."""

from __future__ import annotations

import argparse
import sys
import textwrap
from collections.abc import Callable
from pathlib import Path
from typing import Any, TextIO

from candrive.codec import j1939
from candrive.codec.rolemap import Role
from candrive.commands._common import add_config
from candrive.config import Config
from candrive.protocol import INPUT_ROLES, OUTPUT_ROLES, ours_unit
from candrive.robot import Robot

__all__ = ["WIDTH", "add_subparser", "render", "run"]

WIDTH = 100  # the role map's lines, unless --wide
Write = Callable[[str], None]  # one of check's lines (or several), wrapped at WIDTH


def add_subparser(sub: Any) -> None:
    p = sub.add_parser("check", help="validate the config and DBC, print the role map")
    add_config(p)
    p.add_argument(
        "--wide",
        action="store_true",
        help=f"the role map as one table, a row per role (wider than {WIDTH} columns)",
    )
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from candrive.robot import load_config, load_robot

    cfg = load_config(args.config)
    render(cfg, load_robot(cfg), sys.stdout, wide=args.wide)
    return 0


def _layout(r: Role) -> str:
    s = r.signal
    order = "LE" if s.byte_order == "little_endian" else "BE"
    sign = "float" if s.is_float else ("signed" if s.is_signed else "unsigned")
    return f"{s.start}|{s.length}@{order} {sign}"


def _conversion(r: Role) -> str:
    """How candrive's value becomes the DBC's physical value, then the raw value."""
    s = r.signal
    unit = ours_unit(r.name)
    dbc_unit = s.unit or ""
    parts = []
    if r.spec.mapped and (r.k != 1 or r.c != 0):
        parts.append(f"phys = {r.k:g}·x{'' if r.c == 0 else f' {r.c:+g}'}")
    parts.append(f"raw×{s.scale:g}{'' if s.offset == 0 else f'{s.offset:+g}'}")
    out = ", ".join(parts)
    return f"{out} [{dbc_unit or '-'}] → {unit or '-'}"


def _fit(parts: list[str], indent: int, width: int = WIDTH) -> list[str]:
    """Parts joined by two spaces, wrapped at ``width`` between parts (a continuation
    line indented by ``indent`` + 4)."""
    lines = [" " * indent + parts[0]]
    for part in parts[1:]:
        if len(lines[-1]) + 2 + len(part) > width:
            lines.append(" " * (indent + 4) + part)
        else:
            lines[-1] += "  " + part
    return lines


def render(cfg: Config, robot: Robot, out: TextIO, *, wide: bool = False) -> None:
    """``candrive check``'s report of ``robot`` (docs/configuration.md): the files, the
    feedback, the outputs, the drives, the J1939 node, then the roles by message (or
    ``wide``, one table) and the notes."""
    codec = robot.codec
    rm = codec.roles
    kind = robot.facts
    nodes = " ".join(rm.nodes) or "(none)"

    def w(text: str) -> None:
        """Lines longer than :data:`WIDTH` wrapped under their label (9 columns)."""
        for line in text.split("\n")[:-1] if text.endswith("\n") else [text]:
            if wide or len(line) <= WIDTH or not line[:9].strip() or line[8:9] != " ":
                out.write(line + ("\n" if text.endswith("\n") else ""))
                continue
            out.write("\n".join(textwrap.wrap(line, WIDTH, subsequent_indent=" " * 9)) + "\n")

    w(f"config   {cfg.path}\n")
    w(
        f"dbc      {', '.join(str(p) for p in cfg.can.dbc)} ({rm.message_count} messages; "
        f"nodes: {nodes}; "
        f"our node: {cfg.can.node})\n"
    )
    if codec.uses_fd:
        brs = "with" if cfg.can.fd_brs else "without"
        w(f"bus      CAN FD: FD messages are sent {brs} bit-rate switch (can.fd_brs)\n")
    w(f"robot    {kind.name}\n")
    _feedback(cfg, robot, w)
    w(
        f"outputs  POSE every {rm.output_cycle_s['pose'] * 1e3:g} ms, VELOCITY every "
        f"{rm.output_cycle_s['velocity'] * 1e3:g} ms, DRIVE_STATUS every "
        f"{rm.output_cycle_s['status'] * 1e3:g} ms; commands at "
        f"{cfg.control.command_rate_hz:g} Hz\n\n"
    )
    if robot.devices is not None:
        _drives(cfg, robot, w)
    several = len(cfg.can.dbc) > 1  # then each role's file is shown
    _j1939_node(cfg, robot, w)
    if wide:
        _role_table(robot, several, w)
    else:
        _by_message(robot, several, w)
    _notes(robot, w)


def _feedback(cfg: Config, robot: Robot, w: Write) -> None:
    """The feedback messages, their cycle and timeout, and how they are decoded."""
    rm = robot.codec.roles
    decoder = robot.decoder
    kind = robot.facts
    fb = [rm[n] for n in kind.feedback_roles]
    msgs = sorted({(r.message.frame_id, r.message.name, r.message.cycle_time) for r in fb})
    how = decoder.layout
    if len(msgs) > 1:  # each message with its own cycle
        listed = ", ".join(
            f"{n} (0x{i:03X}, {f'{c:g} ms' if c else 'no GenMsgCycleTime'})" for i, n, c in msgs
        )
    else:
        listed = ", ".join(f"{n} (0x{i:03X})" for i, n, _ in msgs)
    w(f"feedback {listed}: {how}\n")
    src = (
        "control.feedback_cycle_s"
        if cfg.control.feedback_cycle_s is not None
        else "GenMsgCycleTime"
        if len(msgs) == 1
        else "the longest GenMsgCycleTime"
    )
    w(f"         cycle {rm.feedback_cycle_s * 1e3:g} ms ({src})\n")
    if cfg.control.feedback_timeout_s is not None:
        tsrc = "control.feedback_timeout_s"
    else:
        tsrc = f"derived: max(5 × {rm.feedback_cycle_s * 1e3:g} ms, 0.2 s)"
    w(f"         feedback timeout {rm.feedback_timeout_s:g} s ({tsrc})\n")
    for line in decoder.describe():
        w(f"         {line}\n")
    w(f"         decoder: {', '.join(decoder.decoders_used())}\n")


def _j1939_node(cfg: Config, robot: Robot, w: Write) -> None:
    """Our J1939 source address, the NAME claimed and the DM1 sources, if any."""
    rm = robot.codec.roles
    if rm.j1939_address is not None:
        src_a = "can.j1939.address" if cfg.can.j1939.address is not None else "the DBC's IDs"
        w(f"j1939    our source address 0x{rm.j1939_address:02X} ({src_a})\n")
        node = robot.j1939
        if node is not None and node.name is not None:
            then = "".join(f", then 0x{a:02X}" for a in node.address_range)
            w(
                f"         claimed at start as NAME 0x{node.name:016X}{then} "
                "(nothing else is sent for 250 ms)\n"
            )
        if node is not None and node.sources:
            w(f"         DM1 read from {', '.join(node.sources.values())}\n")
        w("\n")


def _role_table(robot: Robot, several: bool, w: Write) -> None:
    """``--wide``: every role in one table, a row each."""
    codec = robot.codec
    rm = codec.roles
    kind = robot.facts
    rows: list[tuple[str, ...]] = [
        ("role", "dir", "message", "id", "j1939", "fd", "signal", "bits", "conversion", "cycle")
    ]
    if several:
        rows[0] += ("file",)
    groups = (
        ("feedback", kind.feedback_roles),
        ("command", kind.command_roles),
        ("input", INPUT_ROLES),
        ("output", OUTPUT_ROLES),
    )
    for _, names in groups:
        for n in names:
            r = rm.get(n)
            if r is None:
                rows.append((n, "-", "(none)", *[""] * 7) + (("",) if several else ()))
                continue
            ct = r.message.cycle_time
            m = r.message
            fid = codec.send_id(m)  # ours: with our J1939 source address
            row: tuple[str, ...] = (
                n,
                r.direction,
                m.name,
                f"0x{fid:08X} (29-bit)" if m.is_extended_frame else f"0x{fid:03X}",
                j1939.describe(fid) if m.is_j1939 else "-",
                "yes" if m.is_fd else "no",
                r.signal.name,
                _layout(r),
                _conversion(r),
                f"{ct} ms" if ct else "event",
            )
            rows.append(row + ((Path(m.source).name,) if several else ()))
    widths = [max(len(row[i]) for row in rows) for i in range(len(rows[0]))]
    for k, cells in enumerate(rows):
        w("  ".join(c.ljust(widths[i]) for i, c in enumerate(cells)).rstrip() + "\n")
        if k == 0:
            w("  ".join("-" * x for x in widths) + "\n")


def _drives(cfg: Config, robot: Robot, w: Write) -> None:
    """The drives as devices: their nodes and COB-IDs, the PDOs, every SDO request of the
    bring-up, candrive's heartbeat and SYNC; with ``drive.eds`` each drive checked
    against its EDS/DCF (a problem is exit 78)."""
    from candrive.devices import canopen as co
    from candrive.devices import cia402 as ds
    from candrive.devices.cia402_node import Cia402Node
    from candrive.shell.eds import check_eds

    parts = robot.devices
    assert parts is not None
    if parts.describe is not None:  # the profile says it (ODrive)
        for line in parts.describe():
            w(f"{line}\n")
        w("\n")
        return
    d = cfg.drive
    mode = ds.MODES[d.mode]
    timing = (
        f"SYNC (0x080) every {d.sync_s * 1e3:g} ms, PDOs synchronous (transmission type 1)"
        if d.sync_s > 0
        else f"TPDOs event-driven every {parts.cycle_s * 1e3:g} ms (transmission type 255)"
    )
    w(f"drives   CiA 402, {mode.name} (0x6060 = {mode.code}); {timing}\n")
    hb = co.cob("heartbeat", d.master_node)
    w(
        f"         candrive: node {d.master_node}, heartbeat 0x{hb:03X} every "
        f"{d.heartbeat_s * 1e3:g} ms; a drive silent {d.heartbeat_timeout_s:g} s is lost\n"
    )
    w(
        f"         the drives react ({d.on_master_loss}, 0x6007 = "
        f"{ds.ON_MASTER_LOSS[d.on_master_loss]}) when candrive is silent {d.master_timeout_s:g} s\n"
    )
    unit = f"{d.velocity_unit_mps:g} m/s per unit of the target and velocity actual"
    w(f"         velocity unit {unit}\n")
    for s in parts.settings:
        n = s.node
        rev = ", reversed (counts and commands negated)" if s.wheel in d.reversed else ""
        w(f"\n{s.who}{rev}\n")
        ids = [
            f"{lay.name.upper()} 0x{lay.cob_id:03X} ("
            + ", ".join(e.name() for e in lay.entries)
            + f"; {lay.length} bytes)"
            for lay in s.layouts()
        ]
        ids += [
            f"EMCY 0x{co.cob('emcy', n):03X}",
            f"SDO 0x{co.cob('sdo_rx', n):03X}/0x{co.cob('sdo_tx', n):03X}",
            f"heartbeat 0x{co.cob('heartbeat', n):03X}",
        ]
        w("\n".join(_fit(ids, 2)) + "\n")
        how = "writes" if s.configure_pdos else "reads (drive.pdo: keep)"
        w(f"  bring-up: NMT enter pre-operational, then SDO {how}:\n")
        for req in Cia402Node(s).writes:
            if req.read:
                w(f"    read  {req.label()}\n")
            else:
                w(f"    write {req.label()} = {req.value} (0x{req.value:X})\n")
        w("  then NMT start; Shutdown, Switch on, Enable operation (target 0 throughout)\n")
    if d.eds:
        w("\n")
        for line in check_eds(cfg, parts):
            w(f"eds      {line}\n")
    w("\n")


def _roles_in_order(robot: Robot) -> list[str]:
    kind = robot.facts
    return [*kind.feedback_roles, *kind.command_roles, *INPUT_ROLES, *OUTPUT_ROLES]


def _by_message(robot: Robot, several: bool, w: Write) -> None:
    """The role map in at most :data:`WIDTH` columns: each message (ID, direction,
    cycle, J1939 fields, FD, file) and under it its roles (signal, bits, conversion)."""
    codec = robot.codec
    rm = codec.roles
    w("roles by message (--wide: one table)\n")
    messages: dict[str, list[Role]] = {}
    missing = []
    for n in _roles_in_order(robot):
        r = rm.get(n)
        if r is None:
            missing.append(n)
        else:
            messages.setdefault(r.message.name, []).append(r)
    name_w = max((len(r.name) for rs in messages.values() for r in rs), default=4)
    sig_w = max(
        (len(f"{r.signal.name} {_layout(r)}") for rs in messages.values() for r in rs), default=4
    )
    for roles in messages.values():
        m = roles[0].message
        fid = codec.send_id(m)
        ct = m.cycle_time
        head = [
            m.name,
            f"0x{fid:08X} (29-bit)" if m.is_extended_frame else f"0x{fid:03X}",
            roles[0].direction,
            f"every {ct} ms" if ct else "event",
        ]
        if m.is_j1939:
            head.append(j1939.describe(fid))
        head.append("CAN FD" if m.is_fd else "classic")
        if several:
            head.append(Path(m.source).name)
        w("\n" + "\n".join(_fit(head, 0)) + "\n")
        for r in roles:
            cells = [
                r.name.ljust(name_w),
                f"{r.signal.name} {_layout(r)}".ljust(sig_w),
                _conversion(r),
            ]
            w("\n".join(line.rstrip() for line in _fit(cells, 2)) + "\n")
    for n in missing:
        if robot.devices is None:  # (the drives' own roles are on their PDOs)
            w(f"\n{n}: (none)\n")


def _notes(robot: Robot, w: Write) -> None:
    notes = list(robot.notes)
    for note in notes:
        w(f"\nnote: {note}")
    if notes:
        w("\n")
    w("\nOK\n")
