"""The DBC codec: roles ↔ frames.  The only module that imports cantools.

At load time every role of the config is resolved to a DBC message and signal and
checked: it exists, its direction suits ``can.node``, counters are unscaled integers,
and command signals can carry the robot's limits.  Received frames are classified into
exactly one of the contract's frame classes; feedback is decoded by a decoder compiled
from cantools' signal definitions (a ``struct.Struct`` for byte-aligned layouts, shifts
and masks on one integer for any other non-multiplexed layout), with cantools itself as
the fallback.  Commands are clamped to the robot's limits and encoded without ever
raising.
"""

from __future__ import annotations

import math
import struct
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cantools
import cantools.database
from cantools.database.errors import UnsupportedDatabaseFormatError

from candrive.config import (
    ARTICULATED,
    COMMAND_ROLES,
    COUNTER_ROLES,
    DIFFERENTIAL,
    FEEDBACK_ROLES,
    INPUT_ROLES,
    OUTPUT_ROLES,
    Config,
    RoleSpec,
)
from candrive.errors import ConfigError
from candrive.frames import (
    CanFrame,
    Command,
    ControlInput,
    FrameClass,
    GoalInput,
    OutFrame,
    SetPoseInput,
)

HALF_PI = 0.5 * math.pi
Decoded = tuple[FrameClass, Any]

# default output cycle times (ms) when the DBC gives none
DEFAULT_OUTPUT_CYCLE_MS = {"pose": 20, "velocity": 20, "status": 100}


# ---------------------------------------------------------------------- bit layouts
@dataclass(frozen=True, slots=True)
class FieldLayout:
    """One signal's position in a payload, as a shift and mask of one integer."""

    name: str
    little_endian: bool
    shift: int  # in the little-endian int (LE) or big-endian int (BE) of the payload
    length: int
    signed: bool
    is_float: bool
    scale: Any
    offset: Any

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1


def field_layout(sig: Any, nbytes: int) -> FieldLayout:
    """Compute the shift of a cantools signal inside an ``nbytes`` payload."""
    if sig.byte_order == "little_endian":
        shift = sig.start
        le = True
    else:
        # Motorola: ``start`` is the MSB in sawtooth numbering; count from the MSB of byte 0.
        seq = 8 * (sig.start // 8) + (7 - sig.start % 8)
        shift = 8 * nbytes - seq - sig.length
        le = False
    return FieldLayout(
        sig.name,
        le,
        shift,
        sig.length,
        bool(sig.is_signed),
        bool(sig.is_float),
        sig.scale,
        sig.offset,
    )


_INT_CODES = {
    (8, True): "b",
    (8, False): "B",
    (16, True): "h",
    (16, False): "H",
    (32, True): "i",
    (32, False): "I",
    (64, True): "q",
    (64, False): "Q",
}
_FLOAT_CODES = {32: "f", 64: "d"}


class FastDecoder:
    """A decoder for some signals of one message, compiled from cantools' definitions.

    ``kind`` tells how: ``"struct"`` (one precompiled ``struct.Struct``), ``"bits"``
    (shifts and masks on the payload as one integer) or ``"cantools"`` (the fallback,
    for multiplexed messages).  :meth:`raw` returns the raw values in signal order,
    :meth:`physical` the values cantools' ``decode`` would give (raw·scale + offset).
    """

    def __init__(self, message: Any, names: Sequence[str]) -> None:
        self.message = message
        self.names = tuple(names)
        self.length = message.length
        sigs = [message.get_signal_by_name(n) for n in self.names]
        self._sigs = sigs
        self._fields = [field_layout(s, self.length) for s in sigs]
        self._struct: struct.Struct | None = None
        self._order: list[int] = []
        self.raw: Callable[[bytes | bytearray], tuple[Any, ...]]
        if message.is_multiplexed() or any(s.length > 64 for s in sigs):
            self.kind = "cantools"
            self.raw = self._raw_cantools
        elif self._compile_struct():
            self.kind = "struct"
            st = self._struct
            assert st is not None
            order = self._order
            if order == list(range(len(order))):
                self.raw = st.unpack_from
            else:
                unpack = st.unpack_from
                self.raw = lambda data: tuple(unpack(data)[i] for i in order)
        else:
            self.kind = "bits"
            self.raw = self._raw_bits
        self._scales = [(s.scale, s.offset) for s in sigs]

    def _compile_struct(self) -> bool:
        fields = self._fields
        if not fields:
            return False
        endians = {f.little_endian for f in fields}
        if len(endians) != 1:
            return False
        le = endians.pop()
        spans = []
        for i, (f, s) in enumerate(zip(fields, self._sigs, strict=True)):
            if f.is_float:
                code = _FLOAT_CODES.get(f.length)
            else:
                code = _INT_CODES.get((f.length, f.signed))
            if code is None:
                return False
            if le:
                if s.start % 8:
                    return False
                byte = s.start // 8
            else:
                if s.start % 8 != 7:
                    return False
                byte = s.start // 8
            spans.append((byte, f.length // 8, code, i))
        spans.sort()
        fmt = "<" if le else ">"
        pos = 0
        for byte, size, code, _ in spans:
            if byte < pos:
                return False  # overlapping signals
            fmt += "x" * (byte - pos) + code
            pos = byte + size
        if pos > self.length:
            return False
        self._struct = struct.Struct(fmt)
        # unpack order → signal order
        pos_of = {i: k for k, (_, _, _, i) in enumerate(spans)}
        self._order = [pos_of[i] for i in range(len(fields))]
        return True

    def _raw_bits(self, data: bytes | bytearray) -> tuple[Any, ...]:
        n = self.length
        buf = bytes(data[:n])
        le_int = int.from_bytes(buf, "little")
        be_int = int.from_bytes(buf, "big")
        out: list[Any] = []
        for f in self._fields:
            v = ((le_int if f.little_endian else be_int) >> f.shift) & f.mask
            if f.is_float:
                out.append(_bits_to_float(v, f.length))
            elif f.signed and v >> (f.length - 1):
                out.append(v - (1 << f.length))
            else:
                out.append(v)
        return tuple(out)

    def raw_batch(self, data: Any) -> list[Any]:
        """Vectorized :meth:`raw` over an (n, 8) uint8 array of zero-padded payloads.

        Returns one int64 (or float64, for float signals) array per signal.  Works for
        every non-multiplexed layout; the result equals :meth:`raw` row by row.
        """
        import numpy as np

        d = np.ascontiguousarray(data, dtype=np.uint8)
        le = d.view("<u8").reshape(-1)
        be = d.view(">u8").reshape(-1).astype(np.uint64)
        out: list[Any] = []
        pad = 8 * (8 - self.length)
        for f in self._fields:
            src = le if f.little_endian else be
            shift = f.shift if f.little_endian else f.shift + pad
            v = (src >> np.uint64(shift)) & np.uint64(f.mask)
            if f.is_float:
                if f.length == 32:
                    out.append(v.astype(np.uint32).view(np.float32).astype(np.float64))
                else:
                    out.append(v.view(np.float64))
            elif f.signed:
                s = np.int64(64 - f.length)
                out.append((v.view(np.int64) << s) >> s)
            else:
                out.append(v.astype(np.int64))
        return out

    def _raw_cantools(self, data: bytes | bytearray) -> tuple[Any, ...]:
        d = self.message.decode(bytes(data[: self.length]), decode_choices=False, scaling=False)
        return tuple(d.get(n, 0) for n in self.names)

    def physical(self, data: bytes | bytearray) -> tuple[Any, ...]:
        return tuple(r * s + o for r, (s, o) in zip(self.raw(data), self._scales, strict=True))


def _bits_to_float(v: int, length: int) -> float:
    if length == 32:
        return float(struct.unpack("<f", v.to_bytes(4, "little"))[0])
    return float(struct.unpack("<d", v.to_bytes(8, "little"))[0])


def _float_to_bits(x: float, length: int) -> int:
    if length == 32:
        return int.from_bytes(struct.pack("<f", x), "little")
    return int.from_bytes(struct.pack("<d", x), "little")


def raw_range(sig: Any) -> tuple[float, float]:
    """The raw values a signal's bits can carry."""
    if sig.is_float:
        big = 3.4028234663852886e38 if sig.length == 32 else 1.7976931348623157e308
        return -big, big
    if sig.is_signed:
        return -(1 << (sig.length - 1)), (1 << (sig.length - 1)) - 1
    return 0, (1 << sig.length) - 1


class FastEncoder:
    """Packs raw values into a message payload (shifts and masks; never raises)."""

    def __init__(self, message: Any) -> None:
        self.message = message
        self.length = message.length
        self.fields = {s.name: field_layout(s, self.length) for s in message.signals}
        self.signals = {s.name: s for s in message.signals}
        self.multiplexed = message.is_multiplexed()

    def pack(self, raws: dict[str, int | float]) -> bytes:
        n = self.length
        le_int = 0
        be_int = 0
        for name, raw in raws.items():
            f = self.fields[name]
            v = _float_to_bits(float(raw), f.length) if f.is_float else int(raw) & f.mask
            if f.little_endian:
                le_int |= v << f.shift
            else:
                be_int |= v << f.shift
        a = le_int.to_bytes(n, "little")
        b = be_int.to_bytes(n, "big")
        return bytes(x | y for x, y in zip(a, b, strict=True))


# ---------------------------------------------------------------------- roles
@dataclass(frozen=True, slots=True)
class Role:
    """A role resolved against the DBC: physical = k·ours + c; raw = (physical − offset)/scale."""

    name: str
    spec: RoleSpec
    message: Any
    signal: Any
    direction: str  # "rx" or "tx"

    @property
    def k(self) -> float:
        return self.spec.scale

    @property
    def c(self) -> float:
        return self.spec.offset

    def ours_range(self) -> tuple[float, float]:
        """The range of candrive values the signal can carry (DBC min/max, else raw)."""
        s = self.signal
        rmin, rmax = raw_range(s)
        pmin = s.minimum if s.minimum is not None else rmin * s.scale + s.offset
        pmax = s.maximum if s.maximum is not None else rmax * s.scale + s.offset
        if s.minimum is None or s.maximum is None:
            lo, hi = sorted((rmin * s.scale + s.offset, rmax * s.scale + s.offset))
            pmin = s.minimum if s.minimum is not None else lo
            pmax = s.maximum if s.maximum is not None else hi
        a, b = (pmin - self.c) / self.k, (pmax - self.c) / self.k
        return (a, b) if a <= b else (b, a)

    def to_ours(self, raw: int | float) -> float:
        s = self.signal
        return float(((raw * s.scale + s.offset) - self.c) / self.k)

    def unit(self) -> str:
        return str(self.signal.unit or "")


def _role_error(cfg: Config, role: str, what: str) -> ConfigError:
    return ConfigError(what, file=cfg.path, where=f"can.signals.{role}")


class Codec:
    """Frames ↔ numbers for one config and DBC.  See the module docstring."""

    def __init__(self, cfg: Config, db: Any | None = None) -> None:
        self.cfg = cfg
        self.kind = cfg.robot.kind
        self.notes: list[str] = []
        self.db = load_dbc(cfg) if db is None else db
        self.roles: dict[str, Role] = {}
        self._resolve_roles()
        self._check_node()
        self._check_counters()
        self._check_command_ranges()
        self._compile()
        self.clamp_count = 0
        self._alive = 0
        self._cmd_decoders: dict[int, FastDecoder] = {}

    # ------------------------------------------------------------------ load-time checks
    def _resolve_roles(self) -> None:
        cfg = self.cfg
        rx = set(FEEDBACK_ROLES[self.kind]) | set(INPUT_ROLES)
        for name, spec in cfg.can.signals.items():
            if spec is None:
                continue
            try:
                msg = self.db.get_message_by_name(spec.message)
            except KeyError:
                names = sorted(m.name for m in self.db.messages)
                raise _role_error(
                    cfg,
                    name,
                    f"no message {spec.message} in "
                    f"{cfg.can.dbc.name} (messages: {', '.join(names)})",
                ) from None
            try:
                sig = msg.get_signal_by_name(spec.signal)
            except KeyError:
                names = [s.name for s in msg.signals]
                raise _role_error(
                    cfg,
                    name,
                    f"message {spec.message} has no signal "
                    f"{spec.signal} (signals: {', '.join(names)})",
                ) from None
            if msg.is_extended_frame:
                raise _role_error(
                    cfg,
                    name,
                    f"message {spec.message} has an extended (29-bit) "
                    "ID; the protocol uses 11-bit IDs",
                )
            self.roles[name] = Role(name, spec, msg, sig, "rx" if name in rx else "tx")

    def _check_node(self) -> None:
        cfg = self.cfg
        node = cfg.can.node
        nodes = [n.name for n in self.db.nodes if n.name != "Vector__XXX"]
        if not nodes:
            self.notes.append("the DBC names no nodes: message directions are not checked")
            return
        if node not in nodes:
            raise ConfigError(
                f"node {node} not in {cfg.can.dbc.name} (nodes: {', '.join(nodes)})",
                file=cfg.path,
                where="can.node",
            )
        for r in self.roles.values():
            msg = r.message
            senders = [s for s in msg.senders if s != "Vector__XXX"]
            receivers = {x for x in r.signal.receivers if x != "Vector__XXX"} | {
                x for x in msg.receivers if x != "Vector__XXX"
            }
            if r.direction == "rx":
                if senders and node in senders:
                    raise _role_error(
                        cfg,
                        r.name,
                        f"{msg.name} is sent by {node}, but role {r.name} must be received by it",
                    )
                if receivers and node not in receivers:
                    raise _role_error(
                        cfg,
                        r.name,
                        f"{msg.name}.{r.signal.name} is not received "
                        f"by {node} (receivers: {', '.join(sorted(receivers))})",
                    )
            elif senders and node not in senders:
                raise _role_error(
                    cfg,
                    r.name,
                    f"{msg.name} is sent by {', '.join(senders)}, "
                    f"but role {r.name} must be sent by {node}",
                )

    def _check_counters(self) -> None:
        cfg = self.cfg
        if self.kind != DIFFERENTIAL:
            return
        for name in COUNTER_ROLES:
            s = self.roles[name].signal
            if s.is_float:
                raise _role_error(
                    cfg, name, f"counter {s.name} is a float signal; counters must be integers"
                )
            if s.scale != 1 or s.offset != 0:
                raise _role_error(
                    cfg,
                    name,
                    f"counter {s.name} is scaled ({s.scale}, "
                    f"{s.offset}); counters must be unscaled integers",
                )
        a, b = (self.roles[n].signal for n in COUNTER_ROLES)
        if (a.length, a.is_signed) != (b.length, b.is_signed):
            raise _role_error(
                cfg, "right_count", "left and right counters differ in width or signedness"
            )

    def _check_command_ranges(self) -> None:
        cfg = self.cfg
        r = cfg.robot
        if self.kind == DIFFERENTIAL:
            need = {
                "left_speed_cmd": (r.max_wheel_speed_mps, "robot.max_wheel_speed_mps"),
                "right_speed_cmd": (r.max_wheel_speed_mps, "robot.max_wheel_speed_mps"),
            }
        else:
            need = {
                "speed_cmd": (r.max_speed_mps, "robot.max_speed_mps"),
                "joint_angle_cmd": (r.max_joint_angle_rad, "robot.max_joint_angle_rad"),
            }
        for role, (limit, key) in need.items():
            rr = self.roles[role]
            lo, hi = rr.ours_range()
            if lo > -limit or hi < limit:
                raise _role_error(
                    cfg,
                    role,
                    f"{rr.spec.name} spans [{lo:g}, {hi:g}] "
                    f"{ours_unit(role)}, which cannot carry {key} = {limit:g}",
                )

    # ------------------------------------------------------------------ compiling
    def _compile(self) -> None:
        cfg = self.cfg
        roles = self.roles
        fb = FEEDBACK_ROLES[self.kind]
        fmsgs = [roles[n].message for n in fb]
        self.split = fmsgs[0].frame_id != fmsgs[1].frame_id
        if self.kind == ARTICULATED and self.split:
            raise _role_error(
                cfg,
                fb[1],
                "speed and joint_angle must be in one message (the "
                "zero-order hold pairs them per frame)",
            )
        # cycle time and staleness
        cycles = [m.cycle_time for m in fmsgs]
        if cfg.control.feedback_cycle_s is not None:
            self.feedback_cycle_s = cfg.control.feedback_cycle_s
        elif all(c for c in cycles):
            self.feedback_cycle_s = max(cycles) / 1000.0
        else:
            raise ConfigError(
                f"required: the DBC gives no GenMsgCycleTime for {fmsgs[0].name}",
                file=cfg.path,
                where="control.feedback_cycle_s",
            )
        self.feedback_timeout_s = (
            cfg.control.feedback_timeout_s
            if cfg.control.feedback_timeout_s is not None
            else max(5 * self.feedback_cycle_s, 0.2)
        )
        if self.feedback_timeout_s <= self.feedback_cycle_s:
            raise ConfigError(
                f"must be longer than the feedback cycle "
                f"({self.feedback_cycle_s:g} s), got {self.feedback_timeout_s:g}",
                file=cfg.path,
                where="control.feedback_timeout_s",
            )
        self.feedback_cycle_us = round(self.feedback_cycle_s * 1e6)
        self.feedback_timeout_us = round(self.feedback_timeout_s * 1e6)
        # output cycles
        self.output_cycle_s: dict[str, float] = {}
        for group, role in (
            ("pose", "pose_x"),
            ("velocity", "velocity_linear"),
            ("status", "status_state"),
        ):
            ct = roles[role].message.cycle_time
            if not ct:
                ct = DEFAULT_OUTPUT_CYCLE_MS[group]
                self.notes.append(
                    f"{roles[role].message.name} has no GenMsgCycleTime; sending it every {ct} ms"
                )
            self.output_cycle_s[group] = ct / 1000.0
        # counters
        if self.kind == DIFFERENTIAL:
            s = roles["left_count"].signal
            self.counter_bits = int(s.length)
            self.counter_signed = bool(s.is_signed)
        else:
            self.counter_bits = 0
            self.counter_signed = False
        # feedback decoders, one per feedback message, signals in role order
        by_msg: dict[int, tuple[Any, list[str]]] = {}
        for n in fb:
            m = roles[n].message
            by_msg.setdefault(m.frame_id, (m, []))[1].append(roles[n].signal.name)
        self.feedback_decoders: dict[int, FastDecoder] = {
            fid: FastDecoder(m, names) for fid, (m, names) in by_msg.items()
        }
        # input decoders
        self._input_handlers: dict[int, tuple[int, Callable[[bytes | bytearray], Decoded]]] = {}
        self._build_feedback_handlers()
        self._build_input_handlers()
        self.input_ids = frozenset(self._input_handlers)
        self.output_ids = frozenset(
            roles[n].message.frame_id for n in COMMAND_ROLES[self.kind] + OUTPUT_ROLES if n in roles
        )
        self.our_ids = self.input_ids | self.output_ids
        self.feedback_ids = frozenset(self.feedback_decoders)
        # encoders
        self._encoders = {
            m.frame_id: FastEncoder(m)
            for m in {r.message for r in roles.values() if r.direction == "tx"}
        }
        self._build_command_encoding()

    def _build_feedback_handlers(self) -> None:
        roles = self.roles
        if self.kind == DIFFERENTIAL:
            lm, rm = roles["left_count"].message, roles["right_count"].message
            if not self.split:
                raw = self.feedback_decoders[lm.frame_id].raw
                fb = FrameClass.FEEDBACK

                def handle(data: bytes | bytearray) -> Decoded:
                    return fb, raw(data)

                self._input_handlers[lm.frame_id] = (lm.length, handle)
            else:
                for side, msg in ((0, lm), (1, rm)):
                    self._input_handlers[msg.frame_id] = (
                        msg.length,
                        _side_handler(self.feedback_decoders[msg.frame_id].raw, side),
                    )
        else:
            sr, jr = roles["speed"], roles["joint_angle"]
            dec = self.feedback_decoders[sr.message.frame_id]
            i_speed = dec.names.index(sr.signal.name)
            i_joint = dec.names.index(jr.signal.name)
            raw = dec.raw
            js, jo = jr.signal.scale, jr.signal.offset
            jk, jc = jr.k, jr.c
            # speed in candrive units = raw·speed_scale + speed_offset
            ss, so = sr.signal.scale, sr.signal.offset
            self.speed_scale = ss / sr.k
            self.speed_offset = (so - sr.c) / sr.k
            speed_float = bool(sr.signal.is_float)
            fb, oor = FrameClass.FEEDBACK, FrameClass.OUT_OF_RANGE
            isfinite = math.isfinite

            def handle(data: bytes | bytearray) -> Decoded:
                r = raw(data)
                sp = r[i_speed]
                phi = ((r[i_joint] * js + jo) - jc) / jk
                if not abs(phi) < HALF_PI or (speed_float and not isfinite(sp)):
                    return oor, None
                return fb, (sp, phi)

            self._input_handlers[sr.message.frame_id] = (sr.message.length, handle)

    def feedback_batch(self, idm: Any, data: Any, sel: Any) -> tuple[Any, Any, Any]:
        """Vectorized decode of feedback frames: what :meth:`classify` gives the rows
        ``sel`` (indices, in order) of ``idm`` (standard IDs, each a feedback ID) and
        ``data`` ((n, 8) uint8, zero-padded beyond each frame's length).

        Returns ``(p0, p1, bad)`` for those rows: the payload's two fields as arrays
        (differential: the raw left and right counts, or the side and its raw count when
        they come in two messages; articulated: the raw speed and the joint angle in
        rad) and whether the row is out of range (articulated; ``classify`` says
        ``out_of_range`` there, and gives no payload).
        """
        import numpy as np

        sel = np.asarray(sel, dtype=np.int64)
        ids = idm[sel]
        n = sel.shape[0]
        bad = np.zeros(n, bool)
        if self.kind == DIFFERENTIAL:
            p0 = np.zeros(n, np.int64)
            p1 = np.zeros(n, np.int64)
            if not self.split:
                fid = self.roles["left_count"].message.frame_id
                p0[:], p1[:] = self.feedback_decoders[fid].raw_batch(data[sel])
            else:
                for side, role in ((0, "left_count"), (1, "right_count")):
                    fid = self.roles[role].message.frame_id
                    rows = ids == fid
                    (p1[rows],) = self.feedback_decoders[fid].raw_batch(data[sel[rows]])
                    p0[rows] = side
            return p0, p1, bad
        sr, jr = self.roles["speed"], self.roles["joint_angle"]
        dec = self.feedback_decoders[sr.message.frame_id]
        vals = dec.raw_batch(data[sel])
        sp = vals[dec.names.index(sr.signal.name)]
        jraw = vals[dec.names.index(jr.signal.name)]
        phi = ((jraw * jr.signal.scale + jr.signal.offset) - jr.c) / jr.k
        bad = ~(np.abs(phi) < HALF_PI)
        if jr.signal.is_float or sr.signal.is_float:
            bad |= ~np.isfinite(sp.astype(np.float64))
        return sp, phi, bad

    def _build_input_handlers(self) -> None:
        roles = self.roles
        groups = {
            "goal": ("goal_x", "goal_y", "goal_theta"),
            "set_pose": ("set_pose_x", "set_pose_y", "set_pose_theta"),
            "control": ("control_command",),
        }
        by_msg: dict[int, list[str]] = {}
        for group_roles in groups.values():
            for n in group_roles:
                fid = roles[n].message.frame_id
                if fid in self._input_handlers and fid not in by_msg:
                    raise _role_error(
                        self.cfg, n, f"{roles[n].message.name} is also the feedback message"
                    )
                by_msg.setdefault(fid, []).append(n)
        ci = FrameClass.COMMAND_INPUT
        oor = FrameClass.OUT_OF_RANGE
        for fid, names in by_msg.items():
            rs = [roles[n] for n in names]
            dec = FastDecoder(rs[0].message, [r.signal.name for r in rs])
            ranges = [(r.signal.minimum, r.signal.maximum) for r in rs]
            cmd_values: frozenset[int] | None = None
            if "control_command" in names:
                ch = roles["control_command"].signal.choices
                known = frozenset(int(c) for c in Command)
                cmd_values = frozenset(int(v) for v in ch) & known if ch else known

            def decode(
                data: bytes | bytearray,
                dec: FastDecoder = dec,
                rs: list[Role] = rs,
                ranges: list[tuple[Any, Any]] = ranges,
                cmd_values: frozenset[int] | None = cmd_values,
                names: list[str] = names,
            ) -> Decoded:
                raws = dec.raw(data)
                events: list[Any] = []
                vals: dict[str, float] = {}
                for n, r, raw, (lo, hi) in zip(names, rs, raws, ranges, strict=True):
                    phys = raw * r.signal.scale + r.signal.offset
                    if not math.isfinite(phys):
                        return oor, None
                    if n == "control_command":
                        if cmd_values is None or int(raw) != raw or int(raw) not in cmd_values:
                            return oor, None
                    elif (lo is not None and phys < lo) or (hi is not None and phys > hi):
                        return oor, None
                    vals[n] = (phys - r.c) / r.k
                if "goal_x" in vals:
                    events.append(
                        GoalInput(
                            vals["goal_x"],
                            vals["goal_y"],
                            vals["goal_theta"],
                            tuple(raws[names.index(n)] for n in groups["goal"]),
                        )
                    )
                if "set_pose_x" in vals:
                    events.append(
                        SetPoseInput(vals["set_pose_x"], vals["set_pose_y"], vals["set_pose_theta"])
                    )
                if "control_command" in vals:
                    events.append(ControlInput(Command(int(raws[names.index("control_command")]))))
                return ci, events[0] if len(events) == 1 else tuple(events)

            # a group split over several messages would need pairing; the contract has none
            for g, gnames in groups.items():
                present = [n for n in gnames if n in names]
                if present and len(present) != len(gnames):
                    raise _role_error(self.cfg, present[0], f"the {g} roles must be in one message")
            self._input_handlers[fid] = (rs[0].message.length, decode)

    # ------------------------------------------------------------------ classification
    def classify(self, frame: CanFrame) -> Decoded:
        """Put a received frame in its class (steps 1–9 of the contract) and decode it.

        Returns ``(class, payload)``; non_monotonic and glitch (steps 10–11) are decided
        by the odometry afterwards.  Nothing a frame carries makes this raise.
        """
        if frame.is_error_frame:
            return FrameClass.ERROR_FRAME, None
        if frame.is_remote_frame:
            return FrameClass.REMOTE, None
        if frame.is_fd:
            return FrameClass.FD_UNEXPECTED, None
        aid = frame.arbitration_id
        if frame.is_extended_id:
            if aid in self.our_ids:
                return FrameClass.EXTENDED_COLLISION, None
            return FrameClass.UNKNOWN_ID, None
        h = self._input_handlers.get(aid)
        if h is None:
            if aid in self.output_ids:
                return FrameClass.OWN_OUTPUT, None
            return FrameClass.UNKNOWN_ID, None
        data = frame.data
        n = len(data)
        if n == 0:
            return FrameClass.EMPTY, None
        if n < h[0]:
            return FrameClass.WRONG_DLC, None
        try:
            return h[1](data)
        except (ValueError, struct.error, OverflowError):  # pragma: no cover - defensive
            return FrameClass.OUT_OF_RANGE, None

    # ------------------------------------------------------------------ encoding
    def _build_command_encoding(self) -> None:
        roles = self.roles
        cmd = [n for n in COMMAND_ROLES[self.kind] if n in roles]
        self.command_ids = tuple(sorted({roles[n].message.frame_id for n in cmd}))
        self.hold_raw: int | None = None
        if self.kind == ARTICULATED:
            ch = roles["joint_angle_cmd"].signal.choices or {}
            for raw, name in ch.items():
                if str(name).upper() == "HOLD":
                    self.hold_raw = int(raw)
            if self.hold_raw is None:
                self.notes.append(
                    f"warning: {roles['joint_angle_cmd'].spec.name} has no HOLD "
                    "value: the zero command sends the last measured joint angle"
                )

    def _raw_for(self, role: str, value: float) -> tuple[int | float, bool]:
        """Candrive value → raw, clamped into the signal's range; never raises."""
        r = self.roles[role]
        s = r.signal
        clamped = False
        if not math.isfinite(value):
            value = 0.0
            clamped = True
        lo, hi = r.ours_range()
        if value < lo:
            value, clamped = lo, True
        elif value > hi:
            value, clamped = hi, True
        phys = r.k * value + r.c
        raw = s.conversion.numeric_scaled_to_raw(phys)
        rmin, rmax = raw_range(s)
        if raw < rmin:
            raw, clamped = rmin, True
        elif raw > rmax:
            raw, clamped = rmax, True
        return raw, clamped

    def _pack(self, values: dict[str, int | float]) -> list[OutFrame]:
        """Group role raws by message and pack each; the alive counter goes with its frame."""
        by_msg: dict[int, dict[str, int | float]] = {}
        for role, raw in values.items():
            r = self.roles[role]
            by_msg.setdefault(r.message.frame_id, {})[r.signal.name] = raw
        return [OutFrame(fid, self._encoders[fid].pack(raws)) for fid, raws in by_msg.items()]

    def _alive_raw(self) -> dict[str, int]:
        if "cmd_alive" not in self.roles:
            return {}
        s = self.roles["cmd_alive"].signal
        v = self._alive
        self._alive = (v + 1) % (1 << s.length)  # packed modulo the width, signed or not
        return {"cmd_alive": v}

    def encode_wheel_speeds(
        self, v_left_mps: float, v_right_mps: float
    ) -> tuple[list[OutFrame], bool]:
        """WHEEL_SPEED_CMD frames for the differential robot; returns (frames, clamped).

        Both wheels are clamped to ±``max_wheel_speed_mps``; the controller already scales
        them together to keep the curvature, so a clamp here means a bug or a limit hit.
        """
        lim = self.cfg.robot.max_wheel_speed_mps
        clamped = False
        vals: dict[str, int | float] = {}
        for role, v in (("left_speed_cmd", v_left_mps), ("right_speed_cmd", v_right_mps)):
            if not math.isfinite(v):
                v, clamped = 0.0, True
            if abs(v) > lim:
                v, clamped = math.copysign(lim, v), True
            raw, c = self._raw_for(role, v)
            clamped |= c
            vals[role] = raw
        vals.update(self._alive_raw())
        if clamped:
            self.clamp_count += 1
        return self._pack(vals), clamped

    def encode_machine_command(
        self, speed_mps: float, joint_angle_rad: float | None
    ) -> tuple[list[OutFrame], bool]:
        """MACHINE_CMD frames; ``joint_angle_rad=None`` means HOLD (the zero command's joint).

        HOLD sends the value table's raw HOLD unscaled and unclamped, or, without one, the
        last measured joint angle, which the caller passes instead of None.
        """
        r = self.cfg.robot
        clamped = False
        if not math.isfinite(speed_mps):
            speed_mps, clamped = 0.0, True
        if abs(speed_mps) > r.max_speed_mps:
            speed_mps, clamped = math.copysign(r.max_speed_mps, speed_mps), True
        sraw, c = self._raw_for("speed_cmd", speed_mps)
        clamped |= c
        vals: dict[str, int | float] = {"speed_cmd": sraw}
        if joint_angle_rad is None:
            if self.hold_raw is None:
                raise ValueError("no HOLD value: pass the last measured joint angle")
            vals["joint_angle_cmd"] = self.hold_raw
        else:
            j = joint_angle_rad
            if not math.isfinite(j):
                j, clamped = 0.0, True
            if abs(j) > r.max_joint_angle_rad:
                j, clamped = math.copysign(r.max_joint_angle_rad, j), True
            jraw, c = self._raw_for("joint_angle_cmd", j)
            clamped |= c
            vals["joint_angle_cmd"] = jraw
        vals.update(self._alive_raw())
        if clamped:
            self.clamp_count += 1
        return self._pack(vals), clamped

    def encode_zero(self, last_joint_angle_rad: float | None = None) -> list[OutFrame] | None:
        """The zero command: both wheels 0, or speed 0 with the joint held.

        Articulated without a HOLD value and without any measured joint angle yet: None
        (send no command at all, per the contract).
        """
        if self.kind == DIFFERENTIAL:
            return self.encode_wheel_speeds(0.0, 0.0)[0]
        if self.hold_raw is not None:
            return self.encode_machine_command(0.0, None)[0]
        if last_joint_angle_rad is None:
            return None
        return self.encode_machine_command(0.0, last_joint_angle_rad)[0]

    def _encode_outputs(self, values: dict[str, float]) -> list[OutFrame]:
        raws: dict[str, int | float] = {}
        for role, v in values.items():
            if role in self.roles:
                raws[role] = self._raw_for(role, v)[0]
        return self._pack(raws)

    def encode_pose(self, x_m: float, y_m: float, theta_rad: float) -> list[OutFrame]:
        return self._encode_outputs({"pose_x": x_m, "pose_y": y_m, "pose_theta": theta_rad})

    def encode_velocity(self, v_mps: float, omega_radps: float) -> list[OutFrame]:
        return self._encode_outputs({"velocity_linear": v_mps, "velocity_angular": omega_radps})

    def encode_status(
        self, state: int, faults: int, warnings: int, goals_reached: int, rejected_frames: int
    ) -> list[OutFrame]:
        """DRIVE_STATUS; the counters wrap at their signal width (RejectedFrames wraps)."""
        vals: dict[str, float] = {
            "status_state": state,
            "status_faults": faults,
            "status_warnings": warnings,
        }
        for role, v in (
            ("status_goals_reached", goals_reached),
            ("status_rejected_frames", rejected_frames),
        ):
            if role in self.roles:
                s = self.roles[role].signal
                vals[role] = v % (1 << s.length) if not s.is_signed else v
        return self._encode_outputs(vals)

    # ------------------------------------------------------------------ the other side
    # What a drive or a host puts on the bus: used by the plant simulator and tests.
    def _encoder_for(self, message: Any) -> FastEncoder:
        enc = self._encoders.get(message.frame_id)
        if enc is None:
            enc = self._encoders[message.frame_id] = FastEncoder(message)
        return enc

    def _raws_for(self, values: Mapping[str, float]) -> list[OutFrame]:
        by_msg: dict[int, tuple[Any, dict[str, int | float]]] = {}
        for role, v in values.items():
            r = self.roles[role]
            raw, _ = self._raw_for(role, v)
            by_msg.setdefault(r.message.frame_id, (r.message, {}))[1][r.signal.name] = raw
        return [OutFrame(fid, self._encoder_for(m).pack(raws)) for fid, (m, raws) in by_msg.items()]

    def encode_counts(self, raw_left: int, raw_right: int) -> list[OutFrame]:
        """WHEEL_ENCODERS frame(s) carrying two counter values (packed modulo the width)."""
        by_msg: dict[int, tuple[Any, dict[str, int | float]]] = {}
        for role, raw in (("left_count", raw_left), ("right_count", raw_right)):
            r = self.roles[role]
            by_msg.setdefault(r.message.frame_id, (r.message, {}))[1][r.signal.name] = raw
        return [OutFrame(fid, self._encoder_for(m).pack(raws)) for fid, (m, raws) in by_msg.items()]

    def encode_counts_side(self, side: int, raw: int) -> OutFrame:
        """One wheel's counter frame, for feedback split over two messages."""
        r = self.roles["left_count" if side == 0 else "right_count"]
        return OutFrame(r.message.frame_id, self._encoder_for(r.message).pack({r.signal.name: raw}))

    def encode_machine_state(self, speed_mps: float, joint_angle_rad: float) -> list[OutFrame]:
        return self._raws_for({"speed": speed_mps, "joint_angle": joint_angle_rad})

    def encode_goal(self, x_m: float, y_m: float, theta_rad: float) -> list[OutFrame]:
        return self._raws_for({"goal_x": x_m, "goal_y": y_m, "goal_theta": theta_rad})

    def encode_set_pose(self, x_m: float, y_m: float, theta_rad: float) -> list[OutFrame]:
        return self._raws_for({"set_pose_x": x_m, "set_pose_y": y_m, "set_pose_theta": theta_rad})

    def encode_control(self, command: Command) -> list[OutFrame]:
        r = self.roles["control_command"]
        return [
            OutFrame(
                r.message.frame_id, self._encoder_for(r.message).pack({r.signal.name: int(command)})
            )
        ]

    def decode_command(self, arbitration_id: int, data: bytes) -> dict[str, float | None] | None:
        """A command frame as the drive reads it: {role: value}; HOLD reads as None."""
        cmd_roles = [
            n
            for n in COMMAND_ROLES[self.kind]
            if n in self.roles and self.roles[n].message.frame_id == arbitration_id
        ]
        if not cmd_roles:
            return None
        msg = self.roles[cmd_roles[0]].message
        if len(data) < msg.length:
            return None
        dec = self._cmd_decoders.get(arbitration_id)
        if dec is None:
            dec = FastDecoder(msg, [self.roles[n].signal.name for n in cmd_roles])
            self._cmd_decoders[arbitration_id] = dec
        out: dict[str, float | None] = {}
        for n, raw in zip(cmd_roles, dec.raw(data), strict=True):
            if n == "joint_angle_cmd" and self.hold_raw is not None and raw == self.hold_raw:
                out[n] = None
            else:
                out[n] = self.roles[n].to_ours(raw)
        return out

    # ------------------------------------------------------------------ helpers for tools
    def pose_resolution(self) -> tuple[float, float]:
        """(metres, radians) of one raw step of the POSE signals."""
        px, pt = self.roles["pose_x"], self.roles["pose_theta"]
        return abs(px.signal.scale / px.k), abs(pt.signal.scale / pt.k)


def _side_handler(
    raw: Callable[[bytes | bytearray], tuple[Any, ...]], side: int
) -> Callable[[bytes | bytearray], Decoded]:
    fb = FrameClass.FEEDBACK

    def handle(data: bytes | bytearray) -> Decoded:
        return fb, (side, raw(data)[0])

    return handle


def ours_unit(role: str) -> str:
    """The contract's unit of a role's candrive value."""
    if role.endswith("count"):
        return "counts"
    if "joint" in role or "theta" in role:
        return "rad"
    if role.startswith(("pose_x", "pose_y", "goal_x", "goal_y", "set_pose_x", "set_pose_y")):
        return "m"
    if role == "velocity_angular":
        return "rad/s"
    if role.startswith("status") or role in ("control_command", "cmd_alive"):
        return ""
    return "m/s"


def load_dbc(cfg: Config) -> Any:
    """Parse the config's DBC with cantools; errors name the file (and line)."""
    path: Path = cfg.can.dbc
    if not path.exists():
        raise ConfigError(f"no such file: {path}", file=cfg.path, where="can.dbc")
    try:
        return cantools.database.load_file(str(path), database_format="dbc", strict=True)
    except UnsupportedDatabaseFormatError as e:
        raise ConfigError(_dbc_parse_message(e), file=path) from None
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"cannot read: {e}", file=path) from None
    except Exception as e:  # cantools raises assorted errors for semantic problems
        raise ConfigError(f"invalid DBC: {e}", file=path) from None


def _dbc_parse_message(e: Exception) -> str:
    err = getattr(e, "e_dbc", None) or e
    line = getattr(err, "line", None)
    col = getattr(err, "column", None)
    if line is not None:
        text = getattr(err, "text", "") or ""
        lines = text.splitlines()
        snippet = lines[line - 1].strip() if 0 < line <= len(lines) else ""
        where = f"line {line}: syntax error" + (f" at column {col}" if col is not None else "")
        return where + (f": {snippet!r}" if snippet else "")
    return f"invalid DBC: {err}"
