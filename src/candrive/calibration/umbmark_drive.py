"""Driving the UMBmark square: on the lockstep harness (simulation) or through a bus.

Either way a run starts at (0, 0, 0) (a fresh harness; on a bus the operator places the
robot on the start mark and the pose is reset), drives the four goals of
:func:`candrive.calibration.solve.square_goals` by go-to-pose, and records the cumulative
integer counts along the way, so that the same motion can be re-integrated with
corrected parameters (the prediction of UMBmark's report).
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from candrive.calibration.facts import CalibrationFacts
from candrive.calibration.solve import square_goals
from candrive.config import Config
from candrive.control.supervisor import Fault, State
from candrive.host.busclient import flag_names
from candrive.host.goal_tracker import (
    BUS_IGNORED_AFTER_S,
    BUS_LAG_S,
    GoalTracker,
    Outcome,
    Verdict,
)
from candrive.kinematics import Pose
from candrive.sim.lockstep import Lockstep

__all__ = ["GOAL_TIMEOUT_S", "RunRecord", "bus_run", "lockstep_run"]

GOAL_TIMEOUT_S = 120.0


@dataclass(slots=True)
class RunRecord:
    """One run of the square."""

    direction: str
    ok: bool
    odometry_end: Pose = Pose(0.0, 0.0, 0.0)
    truth_end: Pose | None = None  # the plant's, in simulation
    counts_l: list[int] = field(default_factory=list)  # cumulative counts along the run
    counts_r: list[int] = field(default_factory=list)
    why: str = ""


def lockstep_run(cfg: Config, plant: Any, side_m: float, direction: str, seed: int) -> RunRecord:
    """One square on a fresh lockstep harness against ``plant`` (the kind's plant
    parameters, their ``seed`` replaced); the truth is the plant's."""
    h = Lockstep(cfg, dataclasses.replace(plant, seed=seed), record=False)
    h.run(0.2)  # the first feedback: the baseline
    rec = RunRecord(direction, ok=False)
    core = h.core

    def sample() -> None:
        counts = core.cumulative_counts
        assert counts is not None  # a robot with wheels (the kind's umbmark)
        n_l, n_r = counts
        rec.counts_l.append(n_l)
        rec.counts_r.append(n_r)

    sample()
    tracker = GoalTracker(GOAL_TIMEOUT_S)
    for goal in square_goals(side_m, direction):
        tracker.send(h.t, core.goals_reached)
        h.send_goal(*goal)
        out = h.follow(tracker, lambda _h: sample())
        if not out.reached:
            rec.why = f"goal {goal} not reached: {_why(out)}"
            return rec

    def settle(h: Lockstep) -> bool:
        sample()
        return False

    h.run(0.3, settle)  # let the last frames in
    rec.ok = True
    rec.odometry_end = h.core.pose
    rec.truth_end = h.plant.pose
    return rec


def bus_run(
    client: Any,
    facts: CalibrationFacts,
    side_m: float,
    direction: str,
    *,
    goal_timeout_s: float = GOAL_TIMEOUT_S,
    settle_s: float = 0.5,
    clock: Callable[[], float] = time.monotonic,
) -> RunRecord:
    """One square through a running daemon: RESET_POSE, the four goals (each followed
    to arrival on DRIVE_STATUS), the drive's feedback counted alongside by an odometry
    of our own (the same codec and gate), and the daemon's POSE at the end."""
    from candrive.frames import HostCommand

    assert facts.umbmark  # a robot with wheels: its counts are what UMBmark re-integrates
    run = _BusSquare(client, facts, direction, clock)
    rec = run.rec
    if not run.wait_status(lambda: True, 2.0):
        rec.why = f"no DRIVE_STATUS on {client.interface}/{client.channel}: is the daemon running?"
        return rec
    client.control(HostCommand.RESET_POSE)
    if not run.wait_status(run.at_origin, 5.0):
        rec.why = f"the pose was not reset (state {run.tel.get('status_state')})"
        return rec
    rec.counts_l.clear()
    rec.counts_r.clear()
    tracker = GoalTracker(goal_timeout_s, lag_s=BUS_LAG_S, ignored_after_s=BUS_IGNORED_AFTER_S)
    for goal in square_goals(side_m, direction):
        out = run.drive_to(goal, tracker)
        if not out.reached:
            rec.why = f"goal {goal} not reached: {_why(out)}"
            return rec

    # the end: the robot standing still (no wheel count has changed over settle_s of
    # feedback time, during which the daemon's POSE, every 20 ms, has caught up), not a
    # fixed wait: a heavy robot, or a loaded computer, takes longer to stop
    if not run.wait_status(lambda: run.last_s - run.moved_s >= settle_s, goal_timeout_s):
        rec.why = f"the robot did not stand still for {settle_s:g} s after the last goal"
        return rec
    tel = run.tel
    x, y, th = tel.get("pose_x"), tel.get("pose_y"), tel.get("pose_theta")
    if x is None or y is None or th is None or len(rec.counts_l) < 2:
        rec.why = "no POSE or no feedback seen during the run"
        return rec
    rec.odometry_end = Pose(x, y, th)
    rec.ok = True
    return rec


class _BusSquare:
    """What :func:`bus_run` hears on the bus: the daemon's outputs (:class:`Telemetry`)
    and the drive's feedback, re-integrated into :attr:`rec`'s counts."""

    def __init__(
        self, client: Any, facts: CalibrationFacts, direction: str, clock: Callable[[], float]
    ) -> None:
        from candrive.core.ingest import Ingest
        from candrive.host.busclient import Telemetry

        self.client = client
        self.clock = clock
        self.tel = Telemetry(client.decoder)
        self.drive = facts.counting()
        self.ingest = Ingest(client.robot, odometry=self.drive.odometry)
        self.rec = RunRecord(direction, ok=False)
        # feedback time (s) of the last update that moved a wheel, and of the last update
        self.moved_s = -1.0
        self.last_s = -1.0

    def pump(self, until: float) -> None:
        """Read the bus until ``until`` or the next DRIVE_STATUS."""
        from candrive.odometry import Outcome as Update

        rec = self.rec
        while self.clock() < until:
            msg = self.client.recv(0.05)
            if msg is None or msg.is_error_frame or msg.is_remote_frame:
                continue
            now = self.clock()
            group = self.tel.feed(msg.arbitration_id, bytes(msg.data), now, msg.is_extended_id)
            if group == "feedback":
                _, outcome = self.ingest.frame(msg, round(msg.timestamp * 1e6))
                if outcome is Update.UPDATE:
                    counts = self.drive.cumulative_counts
                    assert counts is not None
                    n_l, n_r = counts
                    t_s = msg.timestamp
                    if not rec.counts_l or (n_l, n_r) != (rec.counts_l[-1], rec.counts_r[-1]):
                        self.moved_s = t_s
                    self.last_s = t_s
                    rec.counts_l.append(n_l)
                    rec.counts_r.append(n_r)
            if group == "status":
                return

    def wait_status(self, cond: Callable[[], bool], timeout: float) -> bool:
        """True once a DRIVE_STATUS has been seen with ``cond`` true, within ``timeout``."""
        end = self.clock() + timeout
        while self.clock() < end:
            self.pump(end)
            if "status" in self.tel.seen and cond():
                return True
        return False

    def at_origin(self) -> bool:
        """The daemon's pose reset: IDLE or ARRIVED at (0, 0) within 1 mm."""
        tel = self.tel
        x, y = tel.get("pose_x"), tel.get("pose_y")
        return (
            tel.get("status_state") in (State.IDLE, State.ARRIVED)
            and x is not None
            and y is not None
            and abs(x) < 1e-3
            and abs(y) < 1e-3
        )

    def drive_to(self, goal: tuple[float, float, float], tracker: GoalTracker) -> Outcome:
        """Send ``goal`` and follow it on DRIVE_STATUS to its outcome."""
        before = self.tel.status()
        assert before is not None  # a DRIVE_STATUS has been seen
        self.client.goal(*goal)
        tracker.send(self.clock(), before.goals_reached)
        while True:
            now = self.clock()
            if now >= tracker.deadline:
                return tracker.give_up(now)
            self.pump(tracker.deadline)
            status = self.tel.status()
            if status is not None and status.t >= now:  # a DRIVE_STATUS pump returned on
                out = tracker.observe(status)
                if out is not None:
                    return out


def _why(out: Outcome) -> str:
    """What ended a goal not reached, in :attr:`RunRecord.why`."""
    if out.verdict is Verdict.FAULT:
        return f"fault {flag_names(Fault, out.faults)}"
    return str(out.verdict.value)
