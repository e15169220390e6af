"""The operator's inputs, as the drive core takes them (docs/protocol.md, "Host inputs"):
GOAL, SET_POSE, and CONTROL's RESET_POSE, CANCEL, ESTOP and CLEAR_FAULT.

* a goal is refused (counted, logged) while the drives that are devices are not ready
  or no feedback has come yet; else the supervisor takes it, or ignores a repeat;
* SET_POSE and RESET_POSE set the odometry's pose (the rule replay shares,
  :func:`~candrive.core.ingest.pose_input`) and cancel the goal;
* ESTOP faults the supervisor and quick-stops the drives;
* CLEAR_FAULT clears at once, or, with drives that are devices, once every drive is in
  operation again (:class:`~candrive.core.facts.DriveFaults` completes it).

Pure: times are arguments.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass

from candrive.control.supervisor import Fault, Goal, State, Supervisor, Warn
from candrive.core.devices import DeviceSupervisor
from candrive.core.hold import WarningHold
from candrive.core.ingest import pose_input
from candrive.frames import GoalInput, HostCommand, InputEvent, SetPoseInput
from candrive.odometry import Odometry
from candrive.throttle import LogThrottle

__all__ = ["OperatorInputs"]


@dataclass(slots=True)
class OperatorInputs:
    """See the module docstring.  ``has_feedback``: every feedback message heard;
    ``refused``/``ignored``: count a goal refused or ignored."""

    ctl: Supervisor
    odometry: Odometry
    devices: DeviceSupervisor | None
    hold: WarningHold
    log: logging.Logger
    throttle: LogThrottle
    has_feedback: Callable[[], bool]
    refused: Callable[[], None]
    ignored: Callable[[], None]

    def take(self, ev: InputEvent, now: float) -> None:
        """One input, received at ``now``."""
        ctl = self.ctl
        if isinstance(ev, GoalInput):
            self._goal(ev, now)
        elif isinstance(ev, SetPoseInput) or ev.command is HostCommand.RESET_POSE:
            pose_input(self.odometry, ev)
            ctl.cancel(now, self.odometry.pose)
        elif ev.command is HostCommand.CANCEL:
            ctl.cancel(now, self.odometry.pose)
        elif ev.command is HostCommand.ESTOP:
            ctl.fault(Fault.ESTOP, now, self.odometry.pose)
            if self.devices is not None:
                self.devices.estop(now)
        elif ev.command is HostCommand.CLEAR_FAULT:
            dev = self.devices
            if dev is None or ctl.state is not State.FAULT or dev.clear(now):
                ctl.clear_fault(now, self.odometry.pose)
            else:
                self.log.info(
                    "CLEAR_FAULT: the fault clears once every drive is in operation (%s)",
                    dev.not_ready(),
                )

    def _goal(self, ev: GoalInput, now: float) -> None:
        dev = self.devices
        why = None
        if dev is not None and not dev.ready:
            why = f"drives not ready ({dev.not_ready()})"
        elif not self.has_feedback():
            self.hold.warn(Warn.NO_FEEDBACK_YET, now)
            why = "no feedback from the drive yet"
        if why is not None:
            self.refused()
            self.throttle.at(
                now,
                "goal refused",
                logging.WARNING,
                "goal (%.3f, %.3f, %.3f) refused: %s",
                ev.x,
                ev.y,
                ev.theta,
                why,
            )
            return
        ctl = self.ctl
        if not ctl.set_goal(Goal(ev.x, ev.y, ev.theta, ev.raw), now, self.odometry.pose):
            if ctl.state is State.FAULT:
                self.refused()
            else:
                self.ignored()
