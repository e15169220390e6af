"""Supervision both go-to-pose controllers share: states, faults, warnings, transitions.

Theory of operation
-------------------
A controller is a state machine whose state is reported on the bus
(DRIVE_STATUS.State).  Everything that changes that state is an :class:`Event`, and
:data:`TRANSITIONS` says, for every state, which events it accepts and where each one
leads.  :meth:`Supervisor._enter` is the only place the state changes: it looks the
event up in the table and raises :class:`IllegalTransition`, leaving the state as it
was, on an event the current state does not accept.  The controllers decide *when* an
event happens (a phase done, the robot at rest); the table alone decides *what* it does.

The table is the union of both robot kinds: the differential robot moves through
ROTATE_TO_TARGET → DRIVE → ROTATE_TO_HEADING (Hellström (2011), "Inverse kinematics":
rotate, drive, rotate), the articulated machine through FOLLOW_PATH.  docs/go-to-pose.md draws
each kind's part as a state diagram; ``tests/test_supervisor.py`` holds the diagrams and
this table equal.

Supervision rules, events and the commands they give:

==========================  ==========================  ==============================
event                       state afterwards            command
==========================  ==========================  ==============================
ESTOP                       FAULT (ESTOP)               zero from the next tick
stale feedback, bus error,  FAULT (its bit)             zero from the next tick
stall, phase timeout
CANCEL                      STOPPING → IDLE             decelerate within the limits
SET_POSE, RESET_POSE        STOPPING → IDLE             decelerate; goal memory cleared
new, different goal         the goal's first phase      continue smoothly
resent identical goal       unchanged                   unchanged
CLEAR_FAULT, cause gone     IDLE                        zero
CLEAR_FAULT, cause present  FAULT                       zero
==========================  ==========================  ==============================

Put in words:

* Faults latch.  Any fault bit puts the machine in FAULT from every state, drops the
  goal and commands zero at once (no ramp: a fault means the speeds can no longer be
  trusted).  Only CLEAR_FAULT leaves FAULT, and only when no persistent cause (stale
  feedback, bus error) is still present.
* CANCEL (and SET_POSE / RESET_POSE) decelerates a moving machine within the limits
  (STOPPING, then IDLE at rest) and forgets the goal memory; at rest it goes to IDLE.
* A new, different goal is taken in every state but FAULT and continues smoothly; a
  goal equal raw for raw to the active one or to the one just reached changes nothing.

Everything here is pure: time ``t`` (seconds, any monotonic origin) and the pose come in
as arguments; nothing reads a clock or touches a bus.
"""

from __future__ import annotations

import logging
import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import Enum, IntEnum, IntFlag
from types import MappingProxyType

from candrive.kinematics import Pose, wrap_angle
from candrive.throttle import LogThrottle

__all__ = [
    "MOVING",
    "PERSISTENT",
    "TRANSITIONS",
    "Event",
    "Fault",
    "Goal",
    "IllegalTransition",
    "Phase",
    "State",
    "Supervisor",
    "Warn",
    "fault_names",
    "next_state",
]

log = logging.getLogger(__name__)


class State(IntEnum):
    """DRIVE_STATUS.State (the DBC's value table)."""

    IDLE = 0
    ROTATE_TO_TARGET = 1
    DRIVE = 2
    ROTATE_TO_HEADING = 3
    ARRIVED = 4
    STOPPING = 5
    FAULT = 6
    FOLLOW_PATH = 7


class Fault(IntFlag):
    """DRIVE_STATUS.Faults bits (latching)."""

    NONE = 0
    STALE_FEEDBACK = 1
    BUS_ERROR = 2
    ESTOP = 4
    TIMEOUT = 8
    UNREACHABLE = 16
    DRIVE_FAULT = 32  # a drive reports a fault (or a watched ECU's red stop lamp)
    DRIVE_LOST = 64  # a drive's heartbeat is late, it left operational, or it booted
    ADDRESS_LOST = 128  # J1939: our address claim lost, no address left


class Warn(IntFlag):
    """DRIVE_STATUS.Warnings bits (held while the condition holds, plus 1 s)."""

    NONE = 0
    NO_FEEDBACK_YET = 1
    GLITCH = 2
    SEND_DROPPED = 4
    COMMAND_CLAMPED = 8
    ERROR_PASSIVE = 16
    DRIVE_NOT_READY = 32  # a drive is not (yet) in operation: goals refused, zero
    DRIVE_WARNING = 64  # a drive or watched ECU reports a warning


class Event(Enum):
    """What may change the state (the labels of the state diagrams in docs/go-to-pose.md)."""

    GOAL = "goal"  # a new goal, not yet within the position tolerance (differential)
    GOAL_IN_POSITION = "goal in position"  # a new goal within the position tolerance
    GOAL_PATH = "goal path"  # a new goal, its path planned (articulated)
    ALIGNED = "aligned"  # facing the target (or away from it, reversing)
    AT_TARGET = "at target"  # within the position tolerance of the target
    MISALIGNED = "misaligned"  # heading error beyond the realign threshold while driving
    GOAL_REACHED = "goal reached"  # at rest within the tolerances (go-to-pose.md says which)
    REPLAN = "replan"  # the goal is planned again from the current pose (out of tolerance)
    CANCEL = "cancel"  # CANCEL, SET_POSE, RESET_POSE
    AT_REST = "at rest"  # decelerated to zero speed
    FAULT = "fault"  # any fault bit: ESTOP, stale feedback, bus error, stall, timeout, …
    CLEAR_FAULT = "clear fault"  # CLEAR_FAULT with no persistent cause present


MOVING = frozenset(
    {State.ROTATE_TO_TARGET, State.DRIVE, State.ROTATE_TO_HEADING, State.FOLLOW_PATH}
)
# causes that persist: CLEAR_FAULT cannot clear them while present
PERSISTENT = (
    Fault.STALE_FEEDBACK
    | Fault.BUS_ERROR
    | Fault.DRIVE_FAULT
    | Fault.DRIVE_LOST
    | Fault.ADDRESS_LOST
)

_S, _E = State, Event
_GOALS_DIFF = {_E.GOAL: _S.ROTATE_TO_TARGET, _E.GOAL_IN_POSITION: _S.ROTATE_TO_HEADING}
_GOALS_ART = {_E.GOAL_PATH: _S.FOLLOW_PATH}
_GOALS = {**_GOALS_DIFF, **_GOALS_ART}
_ALWAYS = {_E.FAULT: _S.FAULT}

#: state → {event → next state}.  An event missing from a state's row is illegal there.
TRANSITIONS: Mapping[State, Mapping[Event, State]] = MappingProxyType(
    {
        s: MappingProxyType(row)
        for s, row in {
            _S.IDLE: {**_GOALS, _E.CANCEL: _S.IDLE, **_ALWAYS},
            _S.ROTATE_TO_TARGET: {
                **_GOALS_DIFF,
                _E.ALIGNED: _S.DRIVE,
                _E.AT_TARGET: _S.ROTATE_TO_HEADING,
                _E.CANCEL: _S.STOPPING,
                **_ALWAYS,
            },
            _S.DRIVE: {
                **_GOALS_DIFF,
                _E.MISALIGNED: _S.ROTATE_TO_TARGET,
                _E.REPLAN: _S.ROTATE_TO_TARGET,
                _E.AT_TARGET: _S.ROTATE_TO_HEADING,
                _E.CANCEL: _S.STOPPING,
                **_ALWAYS,
            },
            _S.ROTATE_TO_HEADING: {
                **_GOALS_DIFF,
                _E.REPLAN: _S.ROTATE_TO_TARGET,
                _E.GOAL_REACHED: _S.ARRIVED,
                _E.CANCEL: _S.STOPPING,
                **_ALWAYS,
            },
            _S.FOLLOW_PATH: {
                **_GOALS_ART,
                _E.REPLAN: _S.FOLLOW_PATH,
                _E.GOAL_REACHED: _S.ARRIVED,
                _E.CANCEL: _S.STOPPING,
                **_ALWAYS,
            },
            _S.ARRIVED: {**_GOALS, _E.CANCEL: _S.IDLE, **_ALWAYS},
            _S.STOPPING: {**_GOALS, _E.AT_REST: _S.IDLE, _E.CANCEL: _S.STOPPING, **_ALWAYS},
            _S.FAULT: {_E.CLEAR_FAULT: _S.IDLE, **_ALWAYS},
        }.items()
    }
)


class IllegalTransition(RuntimeError):
    """An event the current state does not accept (a bug in a controller)."""

    def __init__(self, state: State, event: Event) -> None:
        self.state = state
        self.event = event
        super().__init__(f"{event.name} is not a transition out of {state.name}")


def next_state(state: State, event: Event) -> State:
    """The state ``event`` leads to from ``state``; :class:`IllegalTransition` if none."""
    nxt = TRANSITIONS[state].get(event)
    if nxt is None:
        raise IllegalTransition(state, event)
    return nxt


@dataclass(frozen=True, slots=True)
class Goal:
    """A goal pose in the odometry frame, with the raw values it arrived as."""

    x: float
    y: float
    theta: float
    raw: tuple[int | float, ...] = ()


@dataclass(slots=True)
class Phase:
    """Bookkeeping of the current moving state, for the stall and phase timeouts."""

    state: State
    started_t: float
    start_xy: tuple[float, float]
    best: float = math.inf  # best progress metric (distance or |angle|)
    best_t: float = 0.0
    direction: int = 0  # sign of motion once committed (no reversal within a phase)


def fault_names(f: Fault) -> str:
    """Fault bits by name (``STALE_FEEDBACK|BUS_ERROR``), ``none`` for none."""
    return "|".join(m.name for m in Fault if m.value and f & m.value and m.name) or "none"


@dataclass(slots=True)
class Supervisor:
    """The supervision both controllers share: goals, their memory, faults, cancel.

    Subclasses plan the goal's first phase (:meth:`_start`) and drive the phases.
    """

    state: State = State.IDLE
    faults: Fault = Fault.NONE
    goal: Goal | None = None
    goals_reached: int = 0
    v: float = 0.0  # commanded linear speed after limiting, m/s
    _just_reached: tuple[int | float, ...] | None = None
    _phase: Phase | None = None
    _causes: Fault = Fault.NONE  # faults whose cause is present now
    transitions: list[tuple[float, State, State]] = field(default_factory=list)
    # the operator's log lines; a host's frames trigger them, so they are throttled (a
    # burst, so that the phases of one goal all show)
    events: LogThrottle = field(default_factory=lambda: LogThrottle(log, 10.0, burst=10))
    _goal_t: float = 0.0  # when the active goal was accepted
    replans: int = 0  # how often the active goal was planned again (see _replan)

    def _enter(self, event: Event, t: float, pose: Pose) -> None:
        """Take ``event`` at time ``t`` by :data:`TRANSITIONS`; raises on an illegal one."""
        state = next_state(self.state, event)
        if state is not self.state:
            self.transitions.append((t, self.state, state))
            if state in MOVING or self.state in MOVING:
                g = self.goal
                self.events.at(
                    t,
                    "phase",
                    logging.INFO,
                    "phase %s → %s at (%.3f, %.3f, %.3f)%s",
                    self.state.name,
                    state.name,
                    pose.x,
                    pose.y,
                    pose.theta,
                    ""
                    if g is None
                    else f", {math.hypot(g.x - pose.x, g.y - pose.y):.4f} m from the goal",
                )
        self.state = state
        self._phase = Phase(state, t, (pose.x, pose.y), best_t=t) if state in MOVING else None

    def _halt(self) -> None:
        """Forget commanded speeds (a fault: zero at once, no ramp)."""
        self.v = 0.0

    def fault(self, bit: Fault, t: float, pose: Pose, *, persistent: bool = False) -> None:
        """Latch a fault: FAULT, goal dropped, zero from the next tick."""
        new = bit & ~self.faults
        self.faults |= bit
        if new:
            what = "e-stop" if bit & Fault.ESTOP else "fault"
            dropped = (
                ""
                if self.goal is None
                else f", goal ({self.goal.x:.3f}, {self.goal.y:.3f}) dropped"
            )
            self.events.at(
                t,
                "fault",
                logging.INFO,
                "%s: %s (faults now %s)%s; commanding zero",
                what,
                fault_names(bit),
                fault_names(self.faults),
                dropped,
            )
        if persistent:
            self._causes |= bit
        self.goal = None
        self._just_reached = None
        self._halt()
        self._enter(Event.FAULT, t, pose)

    def cause_gone(self, bit: Fault) -> None:
        """A persistent cause (stale feedback, bus error) has cleared; the fault stays."""
        self._causes &= ~bit

    def clear_fault(self, t: float, pose: Pose) -> bool:
        """CLEAR_FAULT: leave FAULT for IDLE when no cause is present; returns success."""
        if self.state is not State.FAULT:
            return True
        if self._causes & PERSISTENT:
            self.events.at(
                t,
                "clear",
                logging.INFO,
                "CLEAR_FAULT refused: %s still present",
                fault_names(self._causes & PERSISTENT),
            )
            return False
        self.events.at(
            t, "clear", logging.INFO, "fault cleared (was %s): IDLE", fault_names(self.faults)
        )
        self.faults = Fault.NONE
        self._enter(Event.CLEAR_FAULT, t, pose)
        return True

    def cancel(self, t: float, pose: Pose) -> None:
        """CANCEL (also SET_POSE / RESET_POSE): decelerate to rest, forget goals."""
        self._just_reached = None
        if self.state is State.FAULT:
            return
        if self.goal is not None:
            g = self.goal
            self.events.at(
                t,
                "cancel",
                logging.INFO,
                "cancel: goal (%.3f, %.3f, %.3f) dropped, stopping",
                g.x,
                g.y,
                g.theta,
            )
        self.goal = None
        self._enter(Event.CANCEL, t, pose)

    def set_goal(self, goal: Goal, t: float, pose: Pose) -> bool:
        """A GOAL_POSE.  Returns False when refused (in FAULT) or ignored (identical)."""
        if self.state is State.FAULT:
            return False
        if goal.raw and (
            (self.goal is not None and goal.raw == self.goal.raw) or goal.raw == self._just_reached
        ):
            return False  # a resent identical goal changes nothing
        self.events.at(
            t,
            "goal",
            logging.INFO,
            "goal accepted: (%.3f, %.3f, %.3f) from (%.3f, %.3f, %.3f), %.3f m away%s",
            goal.x,
            goal.y,
            goal.theta,
            pose.x,
            pose.y,
            pose.theta,
            math.hypot(goal.x - pose.x, goal.y - pose.y),
            "" if self.goal is None else " (pre-empts the active goal)",
        )
        self.goal = goal
        self._goal_t = t
        self._just_reached = None
        self.replans = 0
        self._enter(self._start(goal, t, pose), t, pose)
        return True

    def _arrived(self, t: float, pose: Pose) -> None:
        assert self.goal is not None
        g = self.goal
        self.events.at(
            t,
            "arrived",
            logging.INFO,
            "arrived at (%.3f, %.3f, %.3f) in %.1f s: %.4f m, %.4f rad from the goal (odometry)",
            g.x,
            g.y,
            g.theta,
            t - self._goal_t,
            math.hypot(g.x - pose.x, g.y - pose.y),
            abs(wrap_angle(g.theta - pose.theta)),
        )
        self.goals_reached += 1
        self._just_reached = self.goal.raw or None
        self.goal = None
        self._enter(Event.GOAL_REACHED, t, pose)

    def _replan(self, t: float, pose: Pose, limit: int) -> None:
        """The active goal ended out of tolerance: plan it again from ``pose`` (REPLAN),
        at most ``limit`` times a goal; after that it is UNREACHABLE (a fault), never
        chased forever."""
        assert self.goal is not None
        if self.replans >= limit:
            self.fault(Fault.UNREACHABLE, t, pose)
            return
        self.replans += 1
        self.events.at(
            t,
            "replan",
            logging.INFO,
            "re-planning (%d of at most %d) from (%.3f, %.3f), %.4f m from the goal",
            self.replans,
            limit,
            pose.x,
            pose.y,
            math.hypot(self.goal.x - pose.x, self.goal.y - pose.y),
        )
        self._plan_again(pose)
        self._enter(Event.REPLAN, t, pose)

    def _plan_again(self, pose: Pose) -> None:
        """Plan the active goal from ``pose`` before a REPLAN (the controller's own)."""
        raise NotImplementedError

    def _start(self, goal: Goal, t: float, pose: Pose) -> Event:
        """Plan ``goal`` from ``pose``; returns the goal event (which first phase)."""
        raise NotImplementedError  # pragma: no cover - abstract
