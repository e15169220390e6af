"""The host's side of the protocol: send GOAL_POSE, SET_POSE and DRIVE_CONTROL frames and
read what the daemon publishes (POSE, VELOCITY, DRIVE_STATUS), the drive's feedback and
the daemon's commands, through the same codec and DBC as the daemon.

:class:`OutputDecoder` is pure (frames in, values out); :class:`Telemetry` keeps the
latest value of every role with the time it arrived and the message rates, for the
monitor and ``goal --wait``; :class:`BusClient` owns a python-can bus (opened with
``ignore_config=True``, no receive filters: the monitor wants every message).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from candrive.codec.layout import FastDecoder
from candrive.codec.peer import Peer
from candrive.config import Config
from candrive.control.supervisor import Fault, State, Warn
from candrive.frames import HostCommand, OutFrame
from candrive.host.goal_tracker import DriveStatus
from candrive.protocol import OUTPUT_ROLE_GROUPS
from candrive.robot import Robot, load_robot

__all__ = ["GROUPS", "BusClient", "OutputDecoder", "Telemetry", "flag_names", "state_name"]

GROUPS = OUTPUT_ROLE_GROUPS
# frames read past a deadline, at most: what a socket can hold (a bus that stamps its
# frames in another time base would otherwise be read for ever)
LATE_READ_MAX = 10_000


def state_name(value: float | None) -> str:
    if value is None:
        return "?"
    try:
        return State(int(value)).name
    except ValueError:
        return f"state {int(value)}"


def flag_names(flag: type[Fault] | type[Warn], value: float | None) -> str:
    """The names of the bits set, ``none`` for 0, unknown bits as ``bitN``."""
    if value is None:
        return "?"
    v = int(value)
    names = [m.name for m in flag if m.value and v & m.value and m.name]
    known = 0
    for m in flag:
        known |= m.value
    names += [f"bit{i}" for i in range(v.bit_length()) if v & ~known & (1 << i)]
    return ",".join(names) if names else "none"


class OutputDecoder:
    """Frames → {role: value} for the outputs, feedback and command roles of a config."""

    def __init__(self, robot: Robot) -> None:
        codec = robot.codec
        self.codec = codec
        kind = robot.facts
        self._counters = frozenset(kind.counter_roles)
        roles = [r for g in GROUPS.values() for r in g]
        roles += list(kind.feedback_roles) + list(kind.command_roles)
        # by the table keys of their message: the ID and IDE flag, or a J1939 message's
        # PGN and SA (any priority; our PDU1 commands to any destination), as the daemon
        # matches them
        ids = codec.ids
        by_msg: dict[tuple[int, bool], list[str]] = {}
        for r in roles:
            role = codec.roles.get(r)
            if role is None:
                continue
            m = role.message
            by_msg.setdefault((m.frame_id, m.is_extended_frame), []).append(r)
        self._decoders: dict[int, tuple[int, FastDecoder, list[str]]] = {}
        for msg_key, names in by_msg.items():
            msg = codec.roles[names[0]].message
            dec = FastDecoder(msg, [codec.roles[n].signal.name for n in names])
            for key in ids.keys_of(*msg_key):
                self._decoders[key] = (msg.length, dec, names)

        def keys(names: tuple[str, ...]) -> frozenset[int]:
            ms = [codec.roles[r].message for r in names if r in codec.roles]
            return frozenset(k for m in ms for k in ids.keys_of(m.frame_id, m.is_extended_frame))

        self.group_ids = {g: keys(rs) for g, rs in GROUPS.items()}
        self.feedback_ids = keys(kind.feedback_roles)
        self.command_ids = keys(kind.command_roles)

    def key(self, arbitration_id: int, is_extended_id: bool) -> int:
        """A frame's table key (the keys of ``group_ids``, ``feedback_ids``, ...)."""
        return self.codec.ids.match(arbitration_id, is_extended_id)

    def decode(
        self, arbitration_id: int, data: bytes, is_extended_id: bool = False
    ) -> dict[str, float | None] | None:
        """The values a frame carries, in candrive's units; None when it is not ours or
        too short.  Counter roles stay raw integers; a HOLD joint command reads None."""
        entry = self._decoders.get(self.key(arbitration_id, is_extended_id))
        if entry is None or len(data) < entry[0]:
            return None
        _, dec, names = entry
        roles, counters = self.codec.roles, self._counters
        return {
            n: roles[n].value_of(raw, counter=n in counters)
            for n, raw in zip(names, dec.raw(data), strict=True)
        }

    def messages(self) -> dict[int, tuple[str, ...]]:
        """The table key of each message this decoder reads, and the roles it carries."""
        return {k: tuple(names) for k, (_, _, names) in self._decoders.items()}

    def length_of(self, key: int) -> int:
        """The length of the message of table key ``key`` (shorter frames are not decoded)."""
        return self._decoders[key][0]

    def decode_batch(self, key: int, data: npt.NDArray[np.uint8]) -> dict[str, Any]:
        """:meth:`decode` over frames of one message (``key``: :meth:`key`; ``data``:
        (n, ≥ 8), zero padded; the caller has checked their lengths): one array per role,
        counters as int64, a HOLD joint command as NaN."""
        _, dec, names = self._decoders[key]
        out: dict[str, Any] = {}
        roles, counters = self.codec.roles, self._counters
        for n, raw in zip(names, dec.raw_batch(data), strict=True):
            out[n] = roles[n].values_of(raw, counter=n in counters)
        return out


def _int(value: float | None) -> int:
    return 0 if value is None else int(value)


@dataclass(slots=True)
class _Rate:
    """Frames per second over the last ``window_s`` seconds of arrival times."""

    window_s: float = 2.0
    times: deque[float] = field(default_factory=deque)

    def push(self, t: float) -> None:
        self.times.append(t)
        while self.times and t - self.times[0] > self.window_s:
            self.times.popleft()

    def rate(self, now: float) -> float:
        """Over the window up to ``now``, not to the last arrival: once frames stop, the
        rate falls (a rate held at its last value while the view says STALE misleads)."""
        while self.times and now - self.times[0] > self.window_s:
            self.times.popleft()
        n = len(self.times)
        if n < 2:
            return 0.0
        return (n - 1) / max(now - self.times[0], self.times[-1] - self.times[0], 1e-9)


@dataclass
class Telemetry:
    """The latest values and their arrival times (``now`` is the caller's clock, s)."""

    decoder: OutputDecoder
    values: dict[str, float | None] = field(default_factory=dict)
    seen: dict[str, float] = field(default_factory=dict)  # group → last arrival time
    rates: dict[str, _Rate] = field(default_factory=dict)
    frames: int = 0

    def feed(self, arbitration_id: int, data: bytes, now: float, extended: bool = False) -> str:
        """One received frame; returns its group (pose, velocity, status, feedback,
        command) or '' when it is none of ours."""
        vals = self.decoder.decode(arbitration_id, data, extended)
        if vals is None:
            return ""
        self.frames += 1
        self.values.update(vals)
        d = self.decoder
        key = d.key(arbitration_id, extended)
        group = ""
        for g, ids in d.group_ids.items():
            if key in ids:
                group = g
                break
        else:
            if key in d.feedback_ids:
                group = "feedback"
            elif key in d.command_ids:
                group = "command"
        if group:
            self.seen[group] = now
            self.rates.setdefault(group, _Rate()).push(now)
        return group

    def get(self, role: str) -> float | None:
        return self.values.get(role)

    def age(self, group: str, now: float) -> float | None:
        t = self.seen.get(group)
        return None if t is None else now - t

    def rate(self, group: str, now: float) -> float:
        r = self.rates.get(group)
        return 0.0 if r is None else r.rate(now)

    def stale(self, group: str, now: float, cycle_s: float) -> bool:
        """Not heard for three cycles (and at least 0.5 s)."""
        a = self.age(group, now)
        return a is None or a > max(3.0 * cycle_s, 0.5)

    def status(self) -> DriveStatus | None:
        """The last DRIVE_STATUS, at the time it arrived; None before the first."""
        t = self.seen.get("status")
        if t is None:
            return None
        v = self.values
        state, faults, warnings, reached = (
            v.get(r)
            for r in ("status_state", "status_faults", "status_warnings", "status_goals_reached")
        )
        return DriveStatus(t, _int(state), _int(faults), _int(warnings), _int(reached))

    def distance_to(self, x: float, y: float) -> float | None:
        px, py = self.get("pose_x"), self.get("pose_y")
        if px is None or py is None:
            return None
        return math.hypot(x - px, y - py)


class BusClient:
    """A host on the configured bus (see the module docstring)."""

    def __init__(
        self,
        cfg: Config,
        *,
        interface: str | None = None,
        channel: str | None = None,
        robot: Robot | None = None,
    ):
        import can

        from candrive.shell.bus import open_bus

        self.cfg = cfg
        self.robot = load_robot(cfg) if robot is None else robot
        self.codec = self.robot.codec
        self.peer = Peer(self.codec)
        self.interface = interface or cfg.can.interface
        self.channel = channel or cfg.can.channel
        self._can = can
        self.bus: Any = open_bus(
            self.interface, self.channel, bitrate=cfg.can.bitrate, fd=self.codec.uses_fd
        )
        self.decoder = OutputDecoder(self.robot)

    def __enter__(self) -> BusClient:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        if self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def send(self, frames: Iterable[OutFrame]) -> None:
        from candrive.shell.bus import to_message

        for f in frames:
            self.bus.send(to_message(f), timeout=0.2)

    def goal(self, x: float, y: float, theta: float) -> None:
        self.send(self.peer.encode_goal(x, y, theta))

    def set_pose(self, x: float, y: float, theta: float) -> None:
        self.send(self.peer.encode_set_pose(x, y, theta))

    def control(self, command: HostCommand) -> None:
        self.send(self.peer.encode_control(command))

    def recv(self, timeout: float) -> Any:
        """The next frame (a ``can.Message``) or None after ``timeout`` seconds."""
        return self.bus.recv(timeout=timeout)

    def frames_by(self, deadline_s: float) -> Iterator[Any]:
        """The frames received by ``deadline_s`` (wall clock, the time base of their
        timestamps), as they come.  Judged by when each frame reached the socket, not by
        when this process runs: one starved past the deadline still reads what its
        socket held by then (at most :data:`LATE_READ_MAX` frames), and nothing after (the
        first frame received after the deadline ends it, unread)."""
        late = 0
        while True:
            left = deadline_s - time.time()
            msg = self.bus.recv(timeout=max(0.0, min(0.1, left)))
            if msg is None:
                if left <= 0:
                    return
                continue
            if msg.timestamp > deadline_s:
                return
            if left <= 0:
                late += 1
                if late > LATE_READ_MAX:
                    return
            yield msg
