"""``candrive monitor [--plain]``: a live view of what the daemon publishes and receives.

Curses (as ``cantools monitor`` does; the standard library, fine over SSH), laid out for
an 80×24 terminal: pose, velocity, state, fault and warning names, goals reached,
rejected frames, the feedback and command rates, the last wheel (or machine) command
and the drive's feedback, each with the age of its message; a value whose message has
not arrived for three cycles is marked STALE.  On a J1939 node (``can.j1939.name``,
``dm1_sources``): the address candrive's NAME last claimed (it follows a move) and
each watched ECU's lamps and active codes from its last DM1.  Keys: ``g`` goal prompt
(X,Y,THETA with THETA in degrees; Enter sends, Esc abandons), ``c`` cancel, ``e``
estop, ``x`` clear a fault, ``q`` quit.  When stdout is not a terminal, or with
``--plain``, one line per second instead.
"""

from __future__ import annotations

import argparse
import contextlib
import math
import sys
import time
from typing import Any

from candrive.commands._common import UsageError, add_common, described, open_client, parse_pose
from candrive.frames import HostCommand
from candrive.shell.signals import StopFlag, stop_on_signals

__all__ = ["KEYS", "MAX_FRAMES_PER_POLL", "REDRAW_S", "View", "add_subparser", "run"]

KEYS = {"c": HostCommand.CANCEL, "e": HostCommand.ESTOP, "x": HostCommand.CLEAR_FAULT}
REDRAW_S = 0.2
MAX_FRAMES_PER_POLL = 5000


def add_subparser(subparsers: Any) -> None:
    p: argparse.ArgumentParser = subparsers.add_parser(
        "monitor",
        help="live view of POSE, VELOCITY, DRIVE_STATUS, rates; keys g/c/e/x/q",
        description=described(__doc__),
    )
    p.add_argument("--plain", action="store_true", help="one line per second, no curses")
    p.add_argument(
        "--duration", type=float, metavar="S", help="stop after S seconds (default: until q)"
    )
    add_common(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.duration is not None and not args.duration > 0:
        raise UsageError(f"--duration must be > 0 seconds, got {args.duration}")
    with open_client(args) as client, stop_on_signals() as stopped:
        view = View(client, stopped)
        if args.plain or not sys.stdout.isatty():
            return view.plain(args.duration)
        import curses

        return int(curses.wrapper(view.curses, args.duration))


class View:
    """The telemetry of one bus and how to show it."""

    def __init__(self, client: Any, stopped: StopFlag | None = None) -> None:
        from candrive.host.busclient import Telemetry

        self.client = client
        self.stopped = StopFlag() if stopped is None else stopped  # SIGINT, SIGTERM
        self.tel = Telemetry(client.decoder)
        codec = client.codec
        self.cycle = {
            "pose": codec.roles.output_cycle_s.get("pose", 0.02),
            "velocity": codec.roles.output_cycle_s.get("velocity", 0.02),
            "status": codec.roles.output_cycle_s.get("status", 0.1),
            "feedback": codec.roles.feedback_cycle_s,
            "command": 1.0 / client.cfg.control.command_rate_hz,
        }
        self.message = ""
        self.prompt: str | None = None  # the goal being typed
        from candrive.core.j1939 import J1939Node

        node = client.robot.j1939
        # the J1939 node as the bus shows it: our NAME's claims, the watched DM1s
        self.j1939 = None if node is None else J1939Node(node, passive=True)

    # ------------------------------------------------------------------ data
    def poll(self) -> None:
        for _ in range(MAX_FRAMES_PER_POLL):
            msg = self.client.recv(0.0)
            if msg is None:
                return
            if msg.is_error_frame or msg.is_remote_frame:
                continue
            now = time.monotonic()
            if msg.is_extended_id and self.j1939 is not None:
                self.j1939.frame(msg.arbitration_id, bytes(msg.data), now)
                self._follow_address()
            self.tel.feed(msg.arbitration_id, bytes(msg.data), now, msg.is_extended_id)

    def _follow_address(self) -> None:
        """candrive's NAME claimed another address: read its outputs from there."""
        import dataclasses

        from candrive.host.busclient import OutputDecoder

        assert self.j1939 is not None
        a = self.j1939.heard_address
        decoder = self.tel.decoder
        if a is None or a == decoder.codec.j1939_address:
            return
        robot = dataclasses.replace(self.client.robot, codec=decoder.codec.readdressed(a))
        self.tel.decoder = OutputDecoder(robot)

    def j1939_lines(self, now: float) -> list[str]:
        """The J1939 node's lines: candrive's claim, and one per watched ECU."""
        j = self.j1939
        if j is None:
            return []
        out = []
        if j.parts.claims:
            if j.heard_lost:
                where = "none: Cannot Claim Address (ADDRESS_LOST)"
            elif j.heard_address is not None:
                where = f"0x{j.heard_address:02X} claimed"
            else:
                where = "no claim seen yet"
            out.append(f"J1939    address {where}  NAME 0x{j.parts.name:016X}")
        for sa, who in j.parts.sources.items():
            out.append(f"DM1      {who}: {self._dm1(sa, now)}")
        return out

    def _dm1(self, sa: int, now: float) -> str:
        assert self.j1939 is not None
        d = self.j1939.dm1.get(sa)
        if d is None:
            return "none seen"
        lamps = "+".join(d.lamps_on) or "no lamp"
        codes = ", ".join(f"SPN {c.spn} FMI {c.fmi}" for c in d.codes) or "no active code"
        age = now - self.j1939.dm1_at[sa]
        return f"{lamps}; {codes}  ({age:.1f} s ago)"

    def j1939_plain(self) -> str:
        """The J1939 node in the one-line form: `` address=0x80 dm1=TCU(0x03):red:127/3``
        (the lamps on, or ``off``, then each active code as SPN/FMI)."""
        j = self.j1939
        if j is None:
            return ""
        out = ""
        if j.parts.claims:
            a = j.heard_address
            out += " address=" + ("lost" if j.heard_lost else "?" if a is None else f"0x{a:02X}")
        for sa, who in j.parts.sources.items():
            d = j.dm1.get(sa)
            what = "?"
            if d is not None:
                what = "+".join(d.lamps_on) or "off"
                if d.codes:
                    what += ":" + ",".join(f"{c.spn}/{c.fmi}" for c in d.codes)
            out += f" dm1={who.replace(' ', '')}:{what}"
        return out

    def send(self, command: HostCommand) -> None:
        try:
            self.client.control(command)
            self.message = f"sent {command.name}"
        except Exception as e:  # the view stays up; the operator sees why
            self.message = f"{command.name} not sent: {e}"

    def send_goal(self, text: str) -> None:
        from candrive.commands.poses import check_sendable
        from candrive.kinematics import Pose

        try:
            x, y, th = parse_pose(text.strip(), deg=True, what="goal X,Y,THETA (degrees)")
            check_sendable(Pose(x, y, th), self.client.codec, "goal", "goal")
        except UsageError as e:
            self.message = str(e)
            return
        try:
            self.client.goal(x, y, th)
            self.message = f"sent goal {x:.3f}, {y:.3f}, {math.degrees(th):.1f}°"
        except Exception as e:
            self.message = f"goal not sent: {e}"

    def _stale(self, group: str, now: float) -> bool:
        return self.tel.stale(group, now, self.cycle[group])

    def _age(self, group: str, now: float) -> str:
        a = self.tel.age(group, now)
        if a is None:
            return "never"
        return f"{a:5.2f} s" + (" STALE" if self._stale(group, now) else "")

    def _v(self, role: str, fmt: str) -> str:
        v = self.tel.get(role)
        if v is None:
            return "—"
        return format(v, fmt)

    # ------------------------------------------------------------------ lines
    def lines(self, now: float) -> list[str]:
        from candrive.control.supervisor import Fault, Warn
        from candrive.host.busclient import flag_names, state_name

        """The screen, as lines of at most 80 characters."""
        t = self.tel
        p = self.client
        kind = p.robot.facts
        th = t.get("pose_theta")
        th_s = "—" if th is None else f"{math.degrees(th):7.2f}°"
        out = [
            f"candrive monitor  {p.interface}/{p.channel}  {p.cfg.path.name} ({kind.name})",
            "",
            f"State    {state_name(t.get('status_state')):18s} "
            f"status age {self._age('status', now)}",
            f"Faults   {flag_names(Fault, t.get('status_faults'))}",
            f"Warnings {flag_names(Warn, t.get('status_warnings'))}",
            f"Goals reached {self._v('status_goals_reached', '.0f'):6s}"
            f"Rejected frames {self._v('status_rejected_frames', '.0f')}",
            "",
            f"Pose     x {self._v('pose_x', '9.3f')} m  y {self._v('pose_y', '9.3f')} m  "
            f"θ {th_s}   age {self._age('pose', now)}",
            f"Velocity v {self._v('velocity_linear', '7.3f')} m/s  ω "
            f"{self._v('velocity_angular', '7.3f')} rad/s   age {self._age('velocity', now)}",
            "",
            f"Feedback {t.rate('feedback', now):6.1f} Hz  age {self._age('feedback', now)}",
            f"Commands {t.rate('command', now):6.1f} Hz  age {self._age('command', now)}",
        ]
        for title, cells in kind.monitor_rows:  # what the robot kind commands and measures
            parts = []
            for label, role, fmt, unit in cells:
                # a command role that decoded to None (its frame seen) is HOLD
                held = t.get(role) is None and role in t.values
                value = "HOLD" if held else self._v(role, fmt)
                parts.append(f"{label} {value}" + (f" {unit}" if unit else ""))
            out.append(f"{title:<13s} " + "  ".join(parts))
        out += self.j1939_lines(now)
        out += ["", "g goal   c cancel   e estop   x clear fault   q quit"]
        if self.prompt is not None:
            out.append(f"goal X,Y,THETA (degrees): {self.prompt}_")
        else:
            out.append(self.message)
        return [line[:79] for line in out]

    def line(self, now: float) -> str:
        from candrive.control.supervisor import Fault, Warn
        from candrive.host.busclient import flag_names, state_name

        """The one-line form (``--plain``)."""
        t = self.tel
        th = t.get("pose_theta")
        stale = [g for g in ("pose", "status", "feedback", "command") if self._stale(g, now)]
        return (
            f"{state_name(t.get('status_state'))}"
            f" faults={flag_names(Fault, t.get('status_faults'))}"
            f" warnings={flag_names(Warn, t.get('status_warnings'))}"
            f" x={self._v('pose_x', '.3f')} y={self._v('pose_y', '.3f')}"
            f" theta={'—' if th is None else format(math.degrees(th), '.1f')}deg"
            f" v={self._v('velocity_linear', '.3f')} w={self._v('velocity_angular', '.3f')}"
            f" goals={self._v('status_goals_reached', '.0f')}"
            f" rejected={self._v('status_rejected_frames', '.0f')}"
            f" feedback={t.rate('feedback', now):.0f}Hz commands={t.rate('command', now):.0f}Hz"
            + (f" stale={','.join(stale)}" if stale else "")
            + self.j1939_plain()
        )

    # ------------------------------------------------------------------ front ends
    def plain(self, duration: float | None) -> int:
        start = time.monotonic()
        nxt = start + 1.0
        while not self.stopped.is_set() and (
            duration is None or time.monotonic() - start < duration
        ):
            self.poll()
            now = time.monotonic()
            if now >= nxt:
                nxt += 1.0
                print(self.line(now), flush=True)
            self.stopped.wait(0.01)
        return 0

    def curses(self, scr: Any, duration: float | None) -> int:
        import curses

        curses.curs_set(0)
        scr.timeout(20)
        start = time.monotonic()
        drawn = 0.0
        while not self.stopped.is_set() and (
            duration is None or time.monotonic() - start < duration
        ):
            self.poll()
            key = scr.getch()
            if key != -1 and self._key(key):
                return 0
            now = time.monotonic()
            if key != -1 or now - drawn >= REDRAW_S:
                drawn = now
                self._draw(scr, now)
        return 0

    def _key(self, key: int) -> bool:
        """Handle a key; True to quit."""
        if self.prompt is not None:
            if key in (10, 13):
                text, self.prompt = self.prompt, None
                self.send_goal(text)
            elif key == 27:
                self.prompt = None
                self.message = "goal abandoned"
            elif key in (8, 127, 263):  # backspace, DEL, KEY_BACKSPACE
                self.prompt = self.prompt[:-1]
            elif 32 <= key < 127 and len(self.prompt) < 40:
                self.prompt += chr(key)
            return False
        ch = chr(key) if 0 <= key < 256 else ""
        if ch == "q":
            return True
        if ch == "g":
            self.prompt = ""
        elif ch in KEYS:
            self.send(KEYS[ch])
        return False

    def _draw(self, scr: Any, now: float) -> None:
        import curses

        scr.erase()
        h, w = scr.getmaxyx()
        for i, text in enumerate(self.lines(now)):
            if i >= h:
                break
            attr = curses.A_BOLD if "STALE" in text or text.startswith("Faults   E") else 0
            with contextlib.suppress(curses.error):  # the last cell of a tiny window
                scr.addstr(i, 0, text[: max(w - 1, 0)], attr)
        scr.refresh()
