"""The sans-IO drive core: received frames, clock ticks and facts in; frames to send out.

Theory of operation
-------------------
In the spirit of h11's ``Connection``, the core makes every decision and the shell only
reports facts and does I/O.  It never touches a bus or reads a clock.  It is a thin
dispatcher over named machines, each in its own module:

* the **supervisor** (:mod:`candrive.control.supervisor`, inside the kind's
  controller): states, faults and their latching, goals and their idempotency;
* the **ingest** (:mod:`candrive.core.ingest`): frame classes, the odometry, the
  SET_POSE rule — the same pipeline as replay's;
* the **feedback watch** (:mod:`candrive.core.watch`): no feedback yet, stale, resumed;
* the **link health** (:mod:`candrive.core.link`): lost, reopened, refusing, bus-off;
* the **warning hold** (:mod:`candrive.core.hold`) and the **output schedule** with
  the alive counter (:mod:`candrive.core.schedule`);
* the **device supervision** (:mod:`candrive.core.devices`), when the drives are
  devices (``drive.profile``): their bring-up, states, heartbeats and commands;
* the **J1939 node** (:mod:`candrive.core.j1939`), with ``can.j1939.name`` or
  ``dm1_sources``: the address claim, which gates every other frame, and the watched
  ECUs' DM1s.

Around them: the **frame dispatch** (:mod:`candrive.core.dispatch`) routes what is
received to its machine, the **operator's inputs** (:mod:`candrive.core.operator`) act
on goals and commands, and :mod:`candrive.core.facts` turns what the watch, the link,
the drives and the J1939 node found into the supervisor's faults, held warnings and
log lines.

The asyncio daemon and the lockstep simulation drive it with these verbs:

* :meth:`DriveCore.receive` with received frames: a sequence of ``(frame, t_us, rx_s)``
  (the frame's own timestamp in integer µs, for integration, and the monotonic time it
  was received, for deadlines) or :class:`~candrive.frames.FrameArrays` from a bulk
  read, which is classified and decoded as arrays;
* :meth:`DriveCore.tick` at ``control.command_rate_hz`` with the monotonic time: the
  frames to send now, the command first, then POSE, VELOCITY and DRIVE_STATUS when due;
* :meth:`DriveCore.sent` with the outcome of each send attempt, and
  :meth:`DriveCore.link` when the bus is lost, cannot be opened, or is open again;
* :meth:`DriveCore.stop` the moment a stop is requested (a signal handled): from then
  on only the zero command is formed, and :meth:`DriveCore.may_send` refuses a frame
  formed earlier that commands motion, whichever task holds it;
  :meth:`DriveCore.stop_step` then gives the stop sequence, one period at a time;
* :meth:`DriveCore.snapshot` for everything a reader needs, and
  :meth:`DriveCore.persistable` for what the shell writes to the pose file.

Every line a frame or a fact can trigger is logged here, throttled; the shell logs only
its own I/O.
"""

from __future__ import annotations

import dataclasses
import logging
from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import Enum

from candrive.config import Config
from candrive.control.supervisor import Fault, State, Supervisor, Warn
from candrive.core.devices import DeviceSupervisor
from candrive.core.dispatch import VECTOR_MIN, FrameDispatch, Received
from candrive.core.facts import DriveFaults, FeedbackFacts, LinkFacts
from candrive.core.hold import WarningHold
from candrive.core.ingest import Ingest
from candrive.core.j1939 import J1939Node
from candrive.core.link import Fact, Link
from candrive.core.operator import OperatorInputs
from candrive.core.schedule import AliveCounter, OutputSchedule
from candrive.core.watch import FeedbackWatch
from candrive.devices.canopen import SYNC_ID
from candrive.frames import (
    FrameArrays,
    OutFrame,
)
from candrive.kinds.parts import Raws
from candrive.kinematics import Pose
from candrive.robot import Robot
from candrive.throttle import LogThrottle

__all__ = [
    "STOP_ZEROS",
    "VECTOR_MIN",
    "CoreCounters",
    "DriveCore",
    "Received",
    "SendResult",
    "Snapshot",
]

log = logging.getLogger(__name__)

STOP_ZEROS = 3  # the stop sends the zero command this many times, one period apart


class SendResult(Enum):
    """What became of a frame the core asked to send."""

    SENT = "sent"
    REFUSED = "refused"  # the bus would not take it now (queue full, ENOBUFS)
    DROPPED = "dropped"  # not attempted: past its deadline, or no bus to send on


_SEND_FACT = {
    SendResult.SENT: Fact.SENT,
    SendResult.REFUSED: Fact.REFUSED,
    SendResult.DROPPED: Fact.DROPPED,
}


@dataclass(slots=True)
class CoreCounters:
    goals_refused: int = 0
    goals_ignored: int = 0
    commands_sent: int = 0  # command frames formed (handed to the shell to send)
    commands_clamped: int = 0
    send_dropped: int = 0  # frames not sent: refused by the bus, late, or no bus
    withheld_at_stop: int = 0  # motion commands formed before the stop, never sent
    withheld_j1939: int = 0  # frames formed before the J1939 address was lost or moved


@dataclass(frozen=True, slots=True)
class Snapshot:
    """Everything a reader of the core needs, at one instant."""

    pose: Pose
    velocity: tuple[float, float]  # (m/s, rad/s) from the odometry
    body_speeds: tuple[float, float]  # the controller's commanded (m/s, rad/s)
    raw_counts: tuple[int, int] | None  # the last raw feedback values
    joint_angle_rad: float | None
    state: State
    faults: Fault
    warnings: Warn
    goals_reached: int
    has_feedback: bool
    # when the feedback message heard from least recently was last accepted (what
    # staleness judges; with one feedback message, its last accepted frame)
    last_feedback_rx_s: float | None
    frames: dict[str, int]
    rejected: int
    gaps: int
    distance_m: float
    counters: CoreCounters
    link: Link


@dataclass
class DriveCore:
    """See the module docstring.  One instance per daemon run (or simulation).

    ``saved_counts``: the raw counters the pose file was saved with, if any: the first
    feedback is compared with them (a warning when they disagree).  ``bus``: the bus's
    name in log lines (``interface/channel``)."""

    cfg: Config
    robot: Robot
    start: Pose = Pose(0.0, 0.0, 0.0)
    saved_counts: tuple[int, int] | None = None
    bus: str = "bus"
    counters: CoreCounters = field(default_factory=CoreCounters)

    def __post_init__(self) -> None:
        robot = self.robot
        self.codec = robot.codec
        self._drive = robot.drivetrain(self.start)
        self._odo = self._drive.odometry
        self._ctl: Supervisor = self._drive.controller
        self._ingest = Ingest(robot, odometry=self._odo)
        self.period_s = 1.0 / self.cfg.control.command_rate_hz
        self.timeout_s = robot.roles.feedback_timeout_s
        self._watch = FeedbackWatch(
            [m.name for m in robot.decoder.messages], robot.roles.feedback_timeout_s
        )
        self._hold = WarningHold()
        self._outputs_due = OutputSchedule(robot.roles.output_cycle_s)
        self._alive = AliveCounter(self.codec.alive_modulus())
        self._last_tick: float | None = None
        self._log = LogThrottle(log)  # every line a frame can trigger goes through it
        self._stopping = False
        self._stop_steps = 0
        parts = robot.devices
        self._devices = None if parts is None else DeviceSupervisor(parts)
        self._j1939 = None if robot.j1939 is None else J1939Node(robot.j1939)
        self._drive_faults = DriveFaults(self._ctl, self._hold, log)
        self._link = LinkFacts(self._ctl, self._hold, log, self._log, self.bus)
        self._feedback_facts = FeedbackFacts(
            self._watch, self._ctl, log, self._log, self._expecting, self._odo.last_raw,
            self.saved_counts,
        )  # fmt: skip
        self._operator = OperatorInputs(
            self._ctl, self._odo, self._devices, self._hold, log, self._log,
            lambda: self.has_feedback, self._goal_refused, self._goal_ignored,
        )  # fmt: skip
        self._dispatch = FrameDispatch(
            lambda: self.codec, self._ingest, self._watch, self._hold, self._link,
            self._operator, self._devices, self._j1939, self._j1939_facts, self._log,
            lambda: self.pose,
        )  # fmt: skip

    # ------------------------------------------------------------------ state
    @property
    def has_feedback(self) -> bool:
        """Every feedback message has delivered an accepted frame."""
        return self._watch.has_feedback

    @property
    def pose(self) -> Pose:
        return self._odo.pose

    @property
    def state(self) -> State:
        return self._ctl.state

    @property
    def faults(self) -> Fault:
        return self._ctl.faults

    @property
    def controller(self) -> Supervisor:
        """The controller, for inspection (its phase history, its speeds); read only:
        everything that changes it goes through the core's verbs."""
        return self._ctl

    @property
    def cumulative_counts(self) -> tuple[int, int] | None:
        """The integer counts integrated since the start, per wheel (differential), or
        None: what calibration re-integrates."""
        return self._drive.cumulative_counts

    @property
    def goals_reached(self) -> int:
        return self._ctl.goals_reached

    @property
    def body_speeds(self) -> tuple[float, float]:
        """The controller's current body speeds (m/s, rad/s)."""
        return self._drive.body_speeds

    @property
    def link_state(self) -> Link:
        return self._link.health.state

    @property
    def link_recovering(self) -> bool:
        """The link was lost and no frame has gone out since."""
        return self._link.health.recovering

    def warnings(self, now: float) -> Warn:
        w = self._hold.active(now)
        if not self.has_feedback:
            w |= Warn.NO_FEEDBACK_YET
        dev = self._devices
        if dev is not None and not dev.ready and not self._stopping:
            w |= Warn.DRIVE_NOT_READY
        return w

    @property
    def devices(self) -> DeviceSupervisor | None:
        """The device supervision (drives that are devices), for inspection."""
        return self._devices

    @property
    def j1939(self) -> J1939Node | None:
        """The J1939 node (its claim, the watched DM1s), for inspection; ``candrive
        zero`` drives its claim."""
        return self._j1939

    def snapshot(self, now: float) -> Snapshot:
        odo = self._odo
        frames = self._ingest.frames
        oldest = self._watch.oldest()
        return Snapshot(
            pose=odo.pose,
            velocity=odo.velocity(),
            body_speeds=self._drive.body_speeds,
            raw_counts=odo.last_raw(),
            joint_angle_rad=self._drive.joint_angle_rad,
            state=self._ctl.state,
            faults=self._ctl.faults,
            warnings=self.warnings(now),
            goals_reached=self._ctl.goals_reached,
            has_feedback=self.has_feedback,
            last_feedback_rx_s=None if oldest is None else oldest[0],
            frames=frames.as_dict(),
            rejected=frames.rejected,
            gaps=odo.stats.gaps,
            distance_m=odo.distance_m,
            counters=dataclasses.replace(self.counters),
            link=self._link.health.state,
        )

    def persistable(self) -> tuple[Pose, tuple[int, int] | None] | None:
        """What the pose file should hold now (the pose and the raw counters), or None
        before the first feedback: a daemon that has heard nothing knows nothing new."""
        if not self.has_feedback:
            return None
        return self._odo.pose, self._odo.last_raw()

    # ------------------------------------------------------------------ input
    def receive(self, frames: FrameArrays | Sequence[Received]) -> None:
        """Frames received, in order (:class:`~candrive.core.dispatch.FrameDispatch`)."""
        self._dispatch.receive(frames)

    def _goal_refused(self) -> None:
        self.counters.goals_refused += 1

    def _goal_ignored(self) -> None:
        self.counters.goals_ignored += 1

    def _expecting(self) -> str:
        """The feedback the core waits for, in words: its IDs and cycle."""
        ids = ", ".join(f"0x{i:03X}" for i in sorted(self.codec.feedback_ids))
        return f"{ids} every {self.robot.roles.feedback_cycle_s * 1e3:g} ms"

    # ------------------------------------------------------------------ facts
    def link(self, now: float, up: bool, why: str = "", *, opening: bool = False) -> None:
        """The bus is open (``up``), or was lost (``why``: in words, for the log), or
        cannot be opened (``opening``).  A BUS_ERROR fault while it is down; its cause is
        gone only once a frame goes out on the reopened bus (:meth:`sent`)."""
        self._link.link(now, self.pose, up, why, opening)

    def sent(self, now: float, result: SendResult, frame: OutFrame | None = None) -> None:
        """The outcome of one send attempt (of ``frame``, when the shell says which).
        Refusals for longer than :data:`~candrive.core.link.PERSISTENT_SEND_FAILURE_S`
        are a BUS_ERROR fault; the first frame that goes out on an open bus ends the
        cause (the fault stays latched until CLEAR_FAULT).  A J1939 node's claim waits
        its 250 ms from the moment it went out, and goes again when it could not."""
        if frame is not None and self._j1939 is not None:
            self._j1939.sent(frame, result is SendResult.SENT, now)
        if result is not SendResult.SENT:
            self.counters.send_dropped += 1
            self._hold.warn(Warn.SEND_DROPPED, now)
        self._link.sent(now, self.pose, _SEND_FACT[result])

    # ------------------------------------------------------------------ stop
    def stop(self, now: float) -> None:
        """A stop was requested (SIGTERM, SIGINT): from this moment every command the
        core forms is the zero command, and :meth:`may_send` refuses any frame formed
        before that commands motion.  Irreversible: the next session is a new core."""
        self._stopping = True

    @property
    def stopping(self) -> bool:
        return self._stopping

    def may_send(self, frame: OutFrame) -> bool:
        """Whether a frame the core formed may still go out: after :meth:`stop`, no
        frame that commands motion does (it is counted as withheld); a J1939 node
        without its address sends nothing but its claim (:meth:`J1939Node.allows`)."""
        if self._stopping and frame.motion:
            self.counters.withheld_at_stop += 1
            return False
        if self._j1939 is not None and not self._j1939.allows(frame):
            self.counters.withheld_j1939 += 1
            return False
        return True

    # ------------------------------------------------------------------ tick
    def tick(self, now: float) -> list[OutFrame]:
        """One control tick; returns the frames to send now, command first."""
        dt = self.period_s if self._last_tick is None else max(0.0, now - self._last_tick)
        dt = min(dt, 2 * self.period_s)  # after a hiccup, ramps continue, never jump
        self._last_tick = now
        self._feedback_facts.tick(now, self.pose)
        dev = self._devices
        device_frames = [] if dev is None else dev.tick(now)
        if dev is not None:
            self._drive_faults.devices(dev, now, self.pose)
        j = self._j1939
        node_frames = [] if j is None else j.tick(now)
        if j is not None:
            self._j1939_facts(j, now)
            if not j.may_send:  # claiming, or no address left: the node's frames only
                return node_frames
        out: list[OutFrame] = []
        drive = self._drive
        motion = False
        if not self.has_feedback:
            raws, clamped = drive.before_feedback(), False
        elif self._stopping or (dev is not None and not dev.ready):
            raws, clamped = drive.zero(), False
        else:
            raws, clamped = drive.command(now, self.pose, dt)
            motion = raws is not None and raws != drive.zero()
        if clamped:
            self.counters.commands_clamped += 1
            self._hold.warn(Warn.COMMAND_CLAMPED, now)
        if raws is not None:
            out.extend(self._command_frames(raws, motion))
            self.counters.commands_sent += 1
        out.extend(device_frames)
        out.extend(node_frames)
        out.extend(self._outputs(now))
        return out

    def _j1939_facts(self, j: J1939Node, now: float) -> None:
        """What the J1939 node did (:class:`~candrive.core.facts.DriveFaults`), and the
        codec moved with its address."""
        self._drive_faults.j1939(j, now, self.pose)
        a = j.address
        if a is not None and a != self.codec.j1939_address:
            self.codec = self.codec.readdressed(a)

    def _command_frames(self, raws: Raws, motion: bool = False) -> list[OutFrame]:
        """The command's frames: the codec's with the alive counter going with them
        (wrapping at its width), or each drive's RPDO1 (devices); ``motion``: the
        command is not the zero command (see :meth:`may_send`)."""
        if self._devices is not None:
            return self._devices.commands(raws)
        if self._alive.present:
            raws = {**raws, "cmd_alive": self._alive.next()}
        frames = self.codec.pack(raws)
        return [f._replace(motion=True) for f in frames] if motion else frames

    def zero_command(self) -> list[OutFrame]:
        """The zero command, for the shell's stop paths ([] if none can be formed yet);
        drives that are devices get Quick stop and target 0, by RPDO1 and SDO
        (``candrive zero``)."""
        if self._devices is not None:
            return self._j1939_gate(self._devices.zero_frames())
        raws = self._drive.zero()
        return [] if raws is None else self._j1939_gate(self._command_frames(raws))

    def _j1939_gate(self, frames: list[OutFrame]) -> list[OutFrame]:
        """The frames a J1939 node without its address must not send, left out."""
        j = self._j1939
        return frames if j is None else [f for f in frames if j.allows(f)]

    def sync(self) -> tuple[OutFrame, float] | None:
        """The SYNC frame and its period (``drive.sync_s``), or None: no SYNC."""
        parts = self.robot.devices
        if parts is None or parts.sync_s <= 0:
            return None
        return OutFrame(SYNC_ID, b""), parts.sync_s

    def stop_step(self, now: float) -> list[OutFrame] | None:
        """One period of the stop sequence, or None when it is over: the zero command
        three times; drives that are devices: target 0 for three ticks, then Disable
        operation and Shutdown (``docs/cia402.md``, "Stopping"), then candrive's
        heartbeat stops."""
        self._stopping = True
        if self._devices is not None:
            frames = self._devices.stop_step(now)
            self._drive_faults.devices(self._devices, now, self.pose)  # their last lines
            return None if frames is None else self._j1939_gate(frames)
        if self._stop_steps >= STOP_ZEROS:
            return None
        self._stop_steps += 1
        return self.zero_command()

    def _outputs(self, now: float) -> list[OutFrame]:
        out: list[OutFrame] = []
        codec = self.codec
        due = self._outputs_due.due
        if due("pose", now):
            p = self.pose
            out.extend(codec.encode_pose(p.x, p.y, p.theta))
        if due("velocity", now):
            v, w = self._odo.velocity()
            out.extend(codec.encode_velocity(v, w))
        if due("status", now):
            out.extend(
                codec.encode_status(
                    int(self._ctl.state),
                    int(self._ctl.faults),
                    int(self.warnings(now)),
                    self._ctl.goals_reached,
                    self._ingest.frames.rejected,
                )
            )
        return out
