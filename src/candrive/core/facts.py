"""What the core's machines found, as the supervisor and the log take it.

* :class:`FeedbackFacts`: the feedback watch's changes (:mod:`candrive.core.watch`):
  STALE_FEEDBACK latched while a message is stale (its cause gone when it resumes), the
  first feedback's lines, and the counters compared once with the pose file's;
* :class:`LinkFacts`: the bus as the shell reports it (opened, lost, each send's
  outcome) and the controller's error frames, to the link health
  (:mod:`candrive.core.link`): BUS_ERROR latched while its cause is present, the bus's
  lines said once per loss;
* :class:`DriveFaults`: the drives that are devices (:mod:`candrive.core.devices`) and
  the J1939 node's watched ECUs (:mod:`candrive.core.j1939`): DRIVE_FAULT, DRIVE_LOST
  and ADDRESS_LOST latched while their cause is present (a cause both report is gone
  only once gone from both), their warnings held, their events logged, and a pending
  CLEAR_FAULT completed once every drive is in operation.

Pure: times are arguments; the lines go to the drive core's logger, which the core
hands in.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field

from candrive.control.supervisor import Fault, Supervisor, Warn
from candrive.core.devices import DeviceSupervisor
from candrive.core.hold import WarningHold
from candrive.core.j1939 import J1939Node
from candrive.core.link import Fact, Link, LinkHealth
from candrive.core.watch import NO_FEEDBACK_WARN_S, Change, FeedbackWatch
from candrive.frames import CanFrame, ErrorReport, error_report
from candrive.kinematics import Pose
from candrive.throttle import LogThrottle

__all__ = ["DriveFaults", "FeedbackFacts", "LinkFacts"]


@dataclass(slots=True)
class FeedbackFacts:
    """See the module docstring.  ``expecting``: the feedback IDs and cycle, in words
    (for the line said when none has arrived); ``counts``: the last raw counters read;
    ``saved_counts``: the pose file's."""

    watch: FeedbackWatch
    ctl: Supervisor
    log: logging.Logger
    throttle: LogThrottle
    expecting: Callable[[], str]
    counts: Callable[[], tuple[int, int] | None]
    saved_counts: tuple[int, int] | None
    _counts_checked: bool = field(default=False, init=False)

    def tick(self, now: float, pose: Pose) -> None:
        """The watch's changes at ``now``."""
        for change, name, age in self.watch.tick(now):
            if change is Change.STALE:
                self.throttle.at(
                    now, "stale", logging.ERROR, "feedback stale: no %s for %.3f s", name, age
                )
                self.ctl.fault(Fault.STALE_FEEDBACK, now, pose, persistent=True)
            elif change is Change.RESUMED:
                self.throttle.at(
                    now,
                    "resumed",
                    logging.WARNING,
                    "feedback resumed (the STALE_FEEDBACK fault stays until CLEAR_FAULT)",
                )
                self.ctl.cause_gone(Fault.STALE_FEEDBACK)
            elif change is Change.NONE_YET:
                self.log.warning(
                    "no feedback from the drive %.0f s after start (expecting %s): goals are "
                    "refused and zero is commanded until it arrives",
                    NO_FEEDBACK_WARN_S,
                    self.expecting(),
                )
            elif change is Change.ARRIVED:
                self.log.warning("feedback from the drive arrived, %.1f s after start", age)
        if not self._counts_checked and self.watch.has_feedback:
            self._counts_checked = True
            saved, counts = self.saved_counts, self.counts()
            if saved is not None and counts is not None and counts != saved:
                self.log.warning(
                    "the counters read %s, the saved pose was at %s: the drive may have "
                    "been power-cycled or moved while candrive was down",
                    counts,
                    saved,
                )


@dataclass(slots=True)
class LinkFacts:
    """See the module docstring.  ``bus``: the bus's name in the lines
    (``interface/channel``)."""

    ctl: Supervisor
    hold: WarningHold
    log: logging.Logger
    throttle: LogThrottle
    bus: str
    health: LinkHealth = field(default_factory=LinkHealth, init=False)
    _unavailable_said: bool = field(default=False, init=False)

    def fact(self, fact: Fact, now: float, pose: Pose) -> None:
        """A fact for the link health; the BUS_ERROR fault follows its cause."""
        change = self.health.on(fact, now)
        if change is True:
            self.ctl.fault(Fault.BUS_ERROR, now, pose, persistent=True)
        elif change is False:
            self.ctl.cause_gone(Fault.BUS_ERROR)

    def link(self, now: float, pose: Pose, up: bool, why: str, opening: bool) -> None:
        """The bus open (``up``), lost (``why``), or not to be opened (``opening``)."""
        if up:
            self._unavailable_said = False
            self.fact(Fact.OPEN, now, pose)
            return
        if opening:
            if not self._unavailable_said:
                self._unavailable_said = True
                self.log.error("bus %s unavailable: %s; retrying", self.bus, why)
        elif not self.health.recovering:
            self.log.error("bus %s lost: %s; re-opening", self.bus, why)
        self.fact(Fact.DOWN, now, pose)

    def sent(self, now: float, pose: Pose, fact: Fact) -> None:
        """One send's outcome (``SENT``, ``REFUSED``, ``DROPPED``)."""
        if fact is Fact.SENT and self.health.recovering and self.health.state is Link.REOPENED:
            self.log.info("bus %s back: sending again", self.bus)
        self.fact(fact, now, pose)

    def error_frame(self, frame: CanFrame, now: float, pose: Pose) -> None:
        """An error frame of our CAN controller: bus-off, error-passive, recovered."""
        report = error_report(frame.arbitration_id, bytes(frame.data))
        if report is ErrorReport.BUS_OFF:
            self.throttle.at(now, "bus-off", logging.ERROR, "bus-off reported by the controller")
            self.fact(Fact.BUS_OFF, now, pose)
        elif report is ErrorReport.ERROR_PASSIVE:
            self.throttle.at(now, "passive", logging.WARNING, "CAN controller error-passive")
            self.hold.warn(Warn.ERROR_PASSIVE, now)
        elif report is ErrorReport.RECOVERED:
            self.fact(Fact.RECOVERED, now, pose)


class DriveFaults:
    """See the module docstring."""

    def __init__(self, ctl: Supervisor, hold: WarningHold, log: logging.Logger) -> None:
        self._ctl = ctl
        self._hold = hold
        self._log = log
        self.device_causes = Fault.NONE
        self.j1939_causes = Fault.NONE
        # the drives' lines: a bring-up's steps come in bursts; per wheel
        self._lines = LogThrottle(log, 10.0, burst=20)

    def devices(self, dev: DeviceSupervisor, now: float, pose: Pose) -> None:
        """What the drives did since the last tick."""
        for e in dev.drain():
            self._lines.at(e.t, e.wheel, e.level, "%s", e.text)
            if e.event == "emcy" and e.code:
                self._hold.warn(Warn.DRIVE_WARNING, now)
        if dev.warning:
            self._hold.warn(Warn.DRIVE_WARNING, now)
        causes = dev.causes()
        new, gone = causes & ~self.device_causes, self.device_causes & ~causes
        self.device_causes = causes
        ctl = self._ctl
        for bit in (Fault.DRIVE_FAULT, Fault.DRIVE_LOST):
            if new & bit:
                ctl.fault(bit, now, pose, persistent=True)
            elif gone & bit and not self.j1939_causes & bit:
                ctl.cause_gone(bit)
        if dev.clear_pending:
            if new:
                dev.clear_pending = False
                self._log.warning("CLEAR_FAULT not completed: %s", dev.not_ready())
            elif dev.ready:
                dev.clear_pending = False
                if ctl.clear_fault(now, pose):
                    self._log.info("CLEAR_FAULT completed: every drive is in operation")

    def j1939(self, j: J1939Node, now: float, pose: Pose) -> None:
        """What the J1939 node did since the last tick: the amber lamp's warning held,
        a red stop lamp (DRIVE_FAULT) and a lost address (ADDRESS_LOST) latched."""
        for e in j.drain():
            self._lines.at(e.t, e.wheel, e.level, "%s", e.text)
        if j.warning:
            self._hold.warn(Warn.DRIVE_WARNING, now)
        causes = j.causes()
        new, gone = causes & ~self.j1939_causes, self.j1939_causes & ~causes
        self.j1939_causes = causes
        for bit in (Fault.DRIVE_FAULT, Fault.ADDRESS_LOST):
            if new & bit:
                self._ctl.fault(bit, now, pose, persistent=True)
            elif gone & bit and not self.device_causes & bit:
                self._ctl.cause_gone(bit)
