"""Helpers for the SocketCAN tier: processes, a raw-socket bus monitor, candump logs.

Everything here talks to a real kernel ``vcan0``: the daemon and the plant node run as
separate ``candrive`` processes, frames go through raw CAN sockets, and can-utils
(``cansend``, ``candump``, ``canplayer``, ``cangen``) play the host and the field.
Timeouts are generous: inside the TCG guest Python runs 15-20x slower than here.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import os
import re
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, ClassVar

import cantools

from tests.conftest import ROOT, write_config

if TYPE_CHECKING:
    from candrive.frames import OutFrame

VCAN = "vcan0"
CAN_UTILS = ("cansend", "candump", "canplayer", "cangen")
START_TIMEOUT_S = 120.0  # a cold Python start under TCG takes 5-15 s

FEEDBACK_ID = 0x100
CMD_ID = 0x200
GOAL_ID = 0x300
CONTROL_ID = 0x301
POSE_ID = 0x180
STATUS_ID = 0x181
INPUT_IDS = frozenset({0x100, 0x300, 0x301, 0x302})

STATE_ARRIVED = 4
STATE_FAULT = 6
FAULT_BUS_ERROR = 2
CLEAR_FAULT = 3

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
DB = cantools.database.load_file(str(ROOT / "dbc" / "diffdrive.dbc"))
POSE_RESOLUTION = {"X": 0.001, "Y": 0.001, "Theta": 0.0001}
CLASSIC_CONFIG = ROOT / "config" / "diffdrive.yaml"  # what vcan_config copies


def vcan_missing() -> str | None:
    """Why the tier cannot run here, or None."""
    if not Path(f"/sys/class/net/{VCAN}").exists():
        return (
            f"no {VCAN} (on a robot computer: sudo ip link add {VCAN} type vcan && "
            f"sudo ip link set up {VCAN}; anywhere: tests/vcan/run-in-vm.sh)"
        )
    import shutil

    missing = [t for t in CAN_UTILS if shutil.which(t) is None]
    if missing:
        return f"can-utils missing: {', '.join(missing)}"
    return None


def skip_unless(why: str | None, required_by: str, what: str) -> None:
    """Skip, with the reason ``why`` (None: nothing missing), or fail instead where the
    environment variable ``required_by`` says ``what`` must run here."""
    import pytest

    if why is None:
        return
    if os.environ.get(required_by):
        pytest.fail(f"{what} is required here, but: {why}")
    pytest.skip(why)


def require_vcan() -> None:
    """Where vcan0 is missing: skip, or fail under CANDRIVE_REQUIRE_VCAN=1 (the VM runner
    sets it: there vcan0 always exists)."""
    skip_unless(vcan_missing(), "CANDRIVE_REQUIRE_VCAN", "the vcan tier")


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, timeout=30)


def vcan_config(tmp: Path, **edit: object) -> Path:
    """The shipped differential config on socketcan vcan0, state in ``tmp``.

    The feedback timeout is 1 s rather than 0.2 s: the emulated guest can stall a
    process for longer than 0.2 s, and a stale-feedback fault there says nothing.
    """
    base: dict[str, object] = {
        "can.interface": "socketcan",
        "can.channel": VCAN,
        "state.file": str(tmp / "state.json"),
        "state.interval_s": 0.5,
        "control.feedback_timeout_s": 1.0,
    }
    base.update({k.replace("__", "."): v for k, v in edit.items()})
    return write_config(tmp, edit=base)


# ---------------------------------------------------------------- frames


@dataclass(frozen=True, slots=True)
class Frame:
    t: float  # the kernel's receive timestamp (wall clock, comparable to time.time())
    can_id: int
    data: bytes


def encode(name: str, **values: float) -> str:
    """``ID#HEX`` for cansend: a message of the shipped classic DBC by name."""
    msg = DB.get_message_by_name(name)
    return f"{msg.frame_id:03X}#{msg.encode(values).hex().upper()}"


def cansend(frame: str) -> None:
    subprocess.run(["cansend", VCAN, frame], check=True, timeout=30)


def cansend_text(frame: OutFrame) -> str:
    """``ID#HEX`` for cansend; an extended ID in eight digits (which is how cansend
    tells the two apart)."""
    ident = f"{frame.arbitration_id:08X}" if frame.is_extended_id else f"{frame.arbitration_id:03X}"
    return f"{ident}#{frame.data.hex().upper()}"


class Wire:
    """One config's protocol as the tests see it on the bus, through candrive's own codec
    (the daemon's role map, so J1939 and 29-bit IDs come out as the daemon sends them):
    the IDs of the daemon's frames and the drive's feedback, the host's frames, and the
    daemon's frames decoded by their DBC signal names (``X``, ``State``, ``Alive``, ...).
    """

    def __init__(self, cfg: Path) -> None:
        from candrive.codec.peer import Peer
        from candrive.host.busclient import OutputDecoder
        from candrive.robot import load_config, load_robot

        robot = load_robot(load_config(cfg))
        codec = robot.codec
        self.codec = codec
        self.peer = Peer(codec)
        self._decoder = OutputDecoder(robot)
        roles = codec.roles

        def sent_as(role: str) -> tuple[int, bool]:
            m = roles[role].message
            return codec.send_id(m), m.is_extended_frame

        (pose, pose_ext), (status, status_ext) = sent_as("pose_x"), sent_as("status_state")
        cmd, cmd_ext = sent_as(robot.facts.command_roles[0])
        self.pose_id, self.status_id, self.cmd_id = pose, status, cmd
        self.feedback_ids = codec.feedback_ids  # as the drive sends them (the DBC's IDs)
        self.ids = frozenset({pose, status, cmd}) | self.feedback_ids
        # (ID, extended) of what the tests watch: a J1939 config's are all 29-bit
        self.extended = {pose: pose_ext, status: status_ext, cmd: cmd_ext}
        for fid, ext in codec.feedback_keys:
            self.extended[fid] = ext
        self._signal = {n: r.signal.name for n, r in roles.roles.items()}
        # the roles whose signals are integers (scale 1, offset 0), read as ints as cantools
        # reads them: status bits are tested with &
        self._ints = frozenset(
            n
            for n, r in roles.roles.items()
            if not r.signal.is_float
            and isinstance(r.signal.scale, int)
            and isinstance(r.signal.offset, int)
        )
        if robot.devices is not None:  # the drives' RPDOs: their targets are the command
            self._zero: dict[str, Any] | None = None
            return
        zero = robot.drivetrain().zero()
        assert zero is not None
        (frame,) = codec.pack(zero)
        self._zero = self._command(frame.data)

    def decode(self, frame: Frame | tuple[Any, int, bytes]) -> dict[str, Any]:
        """A watched frame's values by signal name, in the signals' units, integer
        signals as ints (a HOLD joint command reads None)."""
        can_id, data = (frame.can_id, frame.data) if isinstance(frame, Frame) else frame[1:]
        values = self._decoder.decode(can_id, data, self.extended[can_id])
        assert values is not None, f"not decodable: {can_id:X}#{data.hex()}"
        return {
            self._signal[role]: int(v) if role in self._ints and v is not None else v
            for role, v in values.items()
        }

    def _command(self, data: bytes) -> dict[str, Any]:
        values = self._decoder.decode(self.cmd_id, data, self.extended[self.cmd_id])
        assert values is not None, f"not a command: {data.hex()}"
        return {k: v for k, v in values.items() if k != "cmd_alive"}

    def is_zero_command(self, data: bytes) -> bool:
        """The kind's zero command (the wheels stopped; a machine's joint held), whatever
        its alive counter."""
        assert self._zero is not None, "drives that are devices: read their RPDO targets"
        return self._command(data) == self._zero

    def goal(self, x: float, y: float, theta: float) -> None:
        """GOAL_POSE from the host (J1939: the host's source address, as the DBC has it)."""
        for f in self.peer.encode_goal(x, y, theta):
            cansend(cansend_text(f))

    def control(self, command: int) -> None:
        from candrive.frames import HostCommand

        for f in self.peer.encode_control(HostCommand(command)):
            cansend(cansend_text(f))


@functools.cache
def classic() -> Wire:
    """The shipped differential config's protocol (the default of the helpers below)."""
    return Wire(CLASSIC_CONFIG)


def goal(x: float, y: float, theta: float, wire: Wire | None = None) -> None:
    (wire or classic()).goal(x, y, theta)


def control(command: int, wire: Wire | None = None) -> None:
    (wire or classic()).control(command)


def decode(frame: Frame | tuple[Any, int, bytes], wire: Wire | None = None) -> dict[str, Any]:
    return (wire or classic()).decode(frame)


def is_zero_command(data: bytes, wire: Wire | None = None) -> bool:
    return (wire or classic()).is_zero_command(data)


class Monitor:
    """The frames of ``ids`` on vcan0 (or ``channel``), read by a raw socket in a thread of the test
    process, with the kernel's timestamps (so a slow reader cannot misdate a frame).

    The socket is re-opened when the interface goes down or disappears, so one monitor
    watches a whole fault scenario.  A kernel filter keeps everything else out.
    """

    def __init__(
        self,
        ids: frozenset[int] | None = None,
        channel: str = VCAN,
        wire: Wire | None = None,
    ) -> None:
        self.wire = wire or classic()
        self.ids = self.wire.ids if ids is None else ids
        self.channel = channel
        self.frames: list[Frame] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._ready = threading.Event()
        self._thread = threading.Thread(target=self._run, name="vcan-monitor", daemon=True)

    def __enter__(self) -> Monitor:
        self._thread.start()
        self._ready.wait(10)
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                s = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
                filters = b"".join(self._filter(i) for i in sorted(self.ids))
                s.setsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, filters)
                s.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
                s.bind((self.channel,))
            except OSError:
                time.sleep(0.05)
                continue
            s.settimeout(0.1)
            self._ready.set()
            with s:
                while not self._stop.is_set():
                    try:
                        raw, anc, _, _ = s.recvmsg(16, socket.CMSG_SPACE(16))
                    except TimeoutError:
                        continue
                    except OSError:
                        break  # down or gone: re-open
                    can_id, dlc = struct.unpack_from("=IB", raw)  # (the EFF flag dropped)
                    sec, nsec = struct.unpack_from("@ll", anc[0][2])
                    f = Frame(sec + nsec * 1e-9, can_id & 0x1FFFFFFF, raw[8 : 8 + dlc])
                    with self._lock:
                        self.frames.append(f)

    def _filter(self, can_id: int) -> bytes:
        """A kernel filter passing exactly this ID with its type (the wire's, else
        standard), so an extended frame never passes for a standard one."""
        eff = socket.CAN_EFF_FLAG
        if self.wire.extended.get(can_id, False):
            return struct.pack("=II", can_id | eff, eff | socket.CAN_EFF_MASK)
        return struct.pack("=II", can_id, eff | socket.CAN_SFF_MASK)

    def of(self, can_id: int, since: float = -1.0) -> list[Frame]:
        with self._lock:
            return [f for f in self.frames if f.can_id == can_id and f.t > since]

    def last(self, can_id: int) -> Frame | None:
        with self._lock:
            for f in reversed(self.frames):
                if f.can_id == can_id:
                    return f
        return None

    def status(self) -> dict[str, Any] | None:
        f = self.last(self.wire.status_id)
        return None if f is None else self.wire.decode(f)

    def wait(self, what: str, pred: Callable[[], bool], timeout: float) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if pred():
                return
            time.sleep(0.02)
        raise AssertionError(f"timed out after {timeout} s waiting for {what}")

    def wait_state(self, state: int, timeout: float, since: float = -1.0) -> dict[str, Any]:
        found: dict[str, Any] = {}

        def pred() -> bool:
            for f in reversed(self.of(self.wire.status_id, since)):
                d = self.wire.decode(f)
                if d["State"] == state:
                    found.update(d)
                    return True
                return False
            return False

        self.wait(f"DRIVE_STATUS State={state} (last: {self.status()})", pred, timeout)
        return found


# ---------------------------------------------------------------- processes


class Proc:
    """A subprocess with its output in a file.  Every one started is in :attr:`live`
    until :meth:`kill_leftovers` (after each test) ends those still running."""

    live: ClassVar[list[Proc]] = []

    def __init__(
        self,
        name: str,
        args: list[str],
        tmp: Path,
        env: dict[str, str] | None = None,
        suffix: str = ".out",
    ):
        self.name = name
        self.log_path = tmp / f"{name}{suffix}"
        self._out = open(self.log_path, "wb")  # noqa: SIM115
        full_env = {**os.environ, "PYTHONUNBUFFERED": "1", **(env or {})}
        self.p = subprocess.Popen(
            args, stdout=self._out, stderr=subprocess.STDOUT, env=full_env, cwd=ROOT
        )
        self.exited_at: float | None = None
        Proc.live.append(self)

    @classmethod
    def kill_leftovers(cls) -> list[str]:
        """Kill what is still running (a test that failed before its clean-up ended
        them): on the one vcan0, they would send into every later test.  Returns
        their names."""
        left = [p for p in cls.live if p.p.poll() is None]
        for proc in left:
            proc.p.kill()
            proc.p.wait()
        cls.live.clear()
        return [p.name for p in left]

    def output(self) -> str:
        return self.log_path.read_text(errors="replace")

    def wait(self, timeout: float = 60.0) -> int:
        try:
            rc = self.p.wait(timeout)
        except subprocess.TimeoutExpired:
            self.p.kill()
            self.p.wait()
            raise AssertionError(f"{self.name} did not exit:\n{self.output()}") from None
        self.exited_at = time.time()
        self._out.close()
        return rc

    def stop(self, sig: int = signal.SIGTERM, timeout: float = 60.0) -> int:
        if self.p.poll() is None:
            self.p.send_signal(sig)
        return self.wait(timeout)

    def kill(self) -> None:
        if self.p.poll() is None:
            self.p.kill()
        self.wait()


def candrive(*args: str) -> list[str]:
    return [sys.executable, "-m", "candrive", *args]


@contextlib.contextmanager
def notify_socket() -> Iterator[tuple[str, socket.socket]]:
    """A NOTIFY_SOCKET in /tmp (never on the 9p share) to see the daemon's READY=1."""
    d = tempfile.mkdtemp(prefix="candrive-notify-", dir="/tmp")
    path = os.path.join(d, "notify")
    s = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
    s.bind(path)
    try:
        yield path, s
    finally:
        s.close()
        with contextlib.suppress(OSError):
            os.unlink(path)
            os.rmdir(d)


class Daemon(Proc):
    """``candrive run --config CFG --channel vcan0``, started and waited for READY=1."""

    def __init__(self, cfg: Path, tmp: Path, name: str = "daemon"):
        self._notify_cm = notify_socket()
        path, self._sock = self._notify_cm.__enter__()
        super().__init__(
            name,
            candrive("run", "--config", str(cfg), "--channel", VCAN),
            tmp,
            env={"NOTIFY_SOCKET": path},
        )
        self.messages: list[str] = []
        self.wait_for_notify("READY=1")

    def wait_for_notify(self, key: str, timeout: float = START_TIMEOUT_S) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if any(key in m.split("\n") for m in self.messages):
                return
            if self.p.poll() is not None:
                raise AssertionError(f"{self.name} exited {self.p.returncode}:\n{self.output()}")
            self._sock.settimeout(0.2)
            with contextlib.suppress(TimeoutError):
                self.messages.append(self._sock.recv(4096).decode())
        raise AssertionError(f"no {key} from {self.name} in {timeout} s:\n{self.output()}")

    def wait(self, timeout: float = 60.0) -> int:
        try:
            return super().wait(timeout)
        finally:
            self._notify_cm.__exit__(None, None, None)

    def summary(self) -> dict[str, int]:
        """The counts of the exit line ``stopped: frames received N (class=n ...)``, and
        ``kernel_dropped``."""
        m = re.search(r"stopped: frames received (\d+) \(([^)]*)\)", self.output())
        assert m, f"no summary line in the daemon's output:\n{self.output()}"
        out = {"received": int(m.group(1))}
        k = re.search(r"dropped by the kernel (\d+);", self.output())
        assert k, f"no kernel drop count in the summary line:\n{self.output()}"
        out["kernel_dropped"] = int(k.group(1))
        for kv in m.group(2).split():
            if "=" in kv:
                k, v = kv.split("=")
                out[k] = int(v)
        return out


class Sim(Proc):
    """``candrive sim --config CFG --channel vcan0``."""

    def __init__(self, cfg: Path, tmp: Path, *extra: str, name: str = "sim"):
        args = candrive("sim", "--config", str(cfg), "--channel", VCAN, *extra)
        super().__init__(name, args, tmp)

    def sent(self) -> int:
        m = re.search(r"candrive sim: sent (\d+) feedback frames", self.output())
        assert m, f"no sent count in the sim's output:\n{self.output()}"
        return int(m.group(1))

    def sent_by_id(self) -> dict[int, int]:
        """The feedback frames the sim says it sent, per frame ID."""
        m = re.search(r"candrive sim: sent \d+ feedback frames \(([^)]*)\)", self.output())
        assert m, f"no per-ID sent counts in the sim's output:\n{self.output()}"
        pairs = (kv.split(": ") for kv in m.group(1).split(", ") if ": " in kv)
        return {int(k, 16): int(v) for k, v in pairs}

    def behind(self) -> dict[float, int]:
        """Per feedback cycle (s): the frames the sim says were due at its end and not
        yet sent (it was starved of CPU); a cycle it kept is 0."""
        m = re.search(r"candrive sim: behind its schedule at the end: (.*) due", self.output())
        said = [] if m is None else re.findall(r"(\d+) of the ([\d.]+) ms cycle", m.group(1))
        return {float(ms) / 1e3: int(n) for n, ms in said}


class Candump(Proc):
    """``candump -L vcan0`` into a log file (the format ``candrive replay`` reads)."""

    def __init__(self, tmp: Path, name: str = "candump"):
        super().__init__(name, ["candump", "-L", VCAN], tmp, suffix=".log")
        time.sleep(0.2)  # candump binds in well under this, even emulated

    @property
    def path(self) -> Path:
        return self.log_path

    def frames(self) -> list[tuple[float, int, bytes]]:
        out = []
        for line in self.output().splitlines():
            m = re.match(r"\((\d+\.\d+)\) \S+ ([0-9A-Fa-f]+)#([0-9A-Fa-f]*)$", line.strip())
            if m:
                out.append((float(m.group(1)), int(m.group(2), 16), bytes.fromhex(m.group(3))))
        return out


def replay(cfg: Path, log: Path) -> dict[str, Any]:
    """``candrive replay --config CFG LOG --json``: the JSON summary.

    Run through the CLI's own entry point in this process, which under emulation saves
    a Python start-up per call.
    """
    from candrive.cli import main

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        rc = main(["replay", "--config", str(cfg), str(log), "--json"])
    assert rc == 0, buf.getvalue()
    return dict(json.loads(buf.getvalue().strip().splitlines()[-1]))


def assert_pose_equal(published: dict[str, Any], pose: dict[str, float]) -> None:
    """A published POSE equals a float pose to the POSE signals' resolution."""
    for sig, key in (("X", "x"), ("Y", "y"), ("Theta", "theta")):
        res = POSE_RESOLUTION[sig]
        assert abs(published[sig] - pose[key]) <= res * (1 + 1e-6), (sig, published, pose)
