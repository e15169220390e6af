"""Go-to-pose for the differential robot: Hellström (2011)'s rotate → drive → rotate, closed loop.

Theory of operation
-------------------
Hellström (2011) reaches any pose with three moves (section "Inverse kinematics"): rotate in
place (v_r = −v_l) until facing the target, drive straight (v_r = v_l) to it, rotate in
place to the target heading.  Open loop, wheel slip and latency would make every move
miss; here each move is a closed-loop phase driven by the odometry pose:

* ROTATE_TO_TARGET turns the short way round (wrapped angles) toward the bearing of the
  target (or its opposite, when reversing is allowed and the target is close behind).
* DRIVE holds the line from where the phase began to the target: the forward speed
  follows v = min(v_ahead, √(2·a·remaining)), and a bounded angular correction steers
  out cross-track and heading error.  A heading error beyond ``realign_rad`` sends the
  robot back to ROTATE_TO_TARGET; it only returns to DRIVE once aligned within the
  heading tolerance, far inside that threshold, so the two cannot chatter.
* ROTATE_TO_HEADING turns to the goal heading, then the goal is ARRIVED.
* A drive that comes to rest out of the position tolerance (past the target after a
  latency the braking did not allow for, wheel slip, or beside it) plans the goal again
  from where it stopped (REPLAN → ROTATE_TO_TARGET, reversing when the target is close
  behind and reversing is allowed), at most ``max_replans`` times; then the goal is
  UNREACHABLE (a fault).  The final rotation re-plans the same way only when it ends
  more than ``drift_factor`` × the position tolerance away (the robot coasted on after
  the drive's stop, or slipped): a margin, so that a goal reached near the tolerance's
  edge is not re-planned over a millimetre of turning.

A phase is skipped when its goal already holds: no rotation when aligned, no drive when
already within the position tolerance.  Speed profiles brake so as to stop on the target
(√(2·a·d) for distance and angle alike, with a margin for the loop's latency), so no
phase overshoots (a latency beyond that margin is what the re-plan above is for).  A
jerk limit ramps the braking up over brake/jerk seconds; half of that counts as latency.
Body speeds are rate limited (``max_accel_mps2``, ``max_angular_accel_radps2``,
optionally ``max_jerk_mps3``) and turned into wheel speeds, which are scaled together
to ``max_wheel_speed_mps`` (keeping the curvature).

Supervision (faults, CANCEL, goals, the transition table) is
:mod:`candrive.control.supervisor`'s.

Everything here is pure: time ``t`` (seconds, any monotonic origin) and the pose come in
as arguments; nothing reads a clock or touches a bus.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field

from candrive.control.limits import (
    clamp,
    jerk_limit,
    rate_limit,
    scale_to_wheel_limit,
    stopping_speed,
)
from candrive.control.supervisor import MOVING, Event, Fault, Goal, State, Supervisor
from candrive.kinematics import Pose, wrap_angle
from candrive.kinematics.diff_drive import wheel_speeds

__all__ = ["DiffParams", "GotoPose", "WheelCommand"]

log = logging.getLogger(__name__)


@dataclass(frozen=True, slots=True)
class DiffParams:
    """Controller parameters: the config's ``robot.*`` and ``control.*`` values (no
    defaults here: the config dataclasses declare them,
    :func:`candrive.kinds.differential.controller_params` copies them over), plus tuning
    with defaults."""

    wheel_separation_m: float  # robot.*: l, m
    max_wheel_speed_mps: float
    v_ahead_mps: float  # control.*
    v_rot_mps: float
    max_accel_mps2: float
    max_angular_accel_radps2: float
    max_jerk_mps3: float | None  # None: no jerk limit
    position_tolerance_m: float
    heading_tolerance_rad: float
    allow_reverse: bool
    reverse_max_distance_m: float
    stall_timeout_s: float
    phase_timeout_s: float
    # tuning (not in the config)
    realign_rad: float = 0.35  # DRIVE → ROTATE_TO_TARGET beyond this heading error
    max_replans: int = 3  # a drive ending out of the position tolerance: re-plan, then UNREACHABLE
    drift_factor: float = 2.0  # the final rotation re-plans beyond this × the position tolerance
    brake_fraction: float = 0.8  # the braking profiles use this share of the limits
    lag_s: float = 0.06  # the loop's latency the profiles allow for (command + feedback)
    k_heading: float = 2.0  # rad/s per rad of heading error while driving
    k_cross: float = 3.0  # rad/s per m of cross-track error at cruise speed
    creep_mps: float = 0.01  # least forward speed until within the position tolerance
    creep_radps: float = 0.02  # least turn rate until within the heading tolerance
    stall_progress_m: float = 0.002  # progress that resets the stall timer
    stall_progress_rad: float = 0.005
    # calibration: the drive turns a wheel's m/s into rotation with the nominal step, so a
    # wheel whose calibrated step s differs gets (nominal step / s) × the wanted speed
    wheel_gain_left: float = 1.0
    wheel_gain_right: float = 1.0

    @property
    def omega_max_radps(self) -> float:
        """Turning in place with the wheels at ±v_rot: ω = 2·v_rot/l (Hellström (2011), eq. 5)."""
        return 2.0 * self.v_rot_mps / self.wheel_separation_m


@dataclass(frozen=True, slots=True)
class WheelCommand:
    """What the differential controller asks for this tick: body and wheel speeds."""

    v_mps: float
    omega_radps: float
    v_left_mps: float
    v_right_mps: float
    zero: bool  # the zero command (a fault, or at rest)


@dataclass(slots=True)
class GotoPose(Supervisor):
    """The differential go-to-pose state machine.  Feed it events; call :meth:`step`."""

    p: DiffParams = field(kw_only=True)
    reverse: bool = False
    omega: float = 0.0
    _accel: float = 0.0  # current linear rate (for the jerk limit)

    def _halt(self) -> None:
        self.v = self.omega = self._accel = 0.0

    def _start(self, goal: Goal, t: float, pose: Pose) -> Event:
        self._choose_direction(goal, pose)
        return self._first_phase(pose)

    def _choose_direction(self, goal: Goal, pose: Pose) -> None:
        """Reverse to a target close behind (``control.allow_reverse``), else face it."""
        dist = math.hypot(goal.x - pose.x, goal.y - pose.y)
        bearing = math.atan2(goal.y - pose.y, goal.x - pose.x)
        behind = abs(wrap_angle(bearing - pose.theta)) > 0.5 * math.pi
        self.reverse = self.p.allow_reverse and behind and dist <= self.p.reverse_max_distance_m

    def _plan_again(self, pose: Pose) -> None:
        assert self.goal is not None
        self._choose_direction(self.goal, pose)

    def _first_phase(self, pose: Pose) -> Event:
        assert self.goal is not None
        if math.hypot(self.goal.x - pose.x, self.goal.y - pose.y) <= self.p.position_tolerance_m:
            return Event.GOAL_IN_POSITION
        return Event.GOAL

    # ------------------------------------------------------------------ per tick
    def step(self, t: float, pose: Pose, dt_s: float) -> WheelCommand:
        """One control tick at time ``t`` with the current odometry pose."""
        p = self.p
        if self.state is State.FAULT:
            self.v = self.omega = self._accel = 0.0
            return WheelCommand(0.0, 0.0, 0.0, 0.0, True)
        v_t, w_t = 0.0, 0.0
        # phases may complete several in one tick (a skipped rotation, say)
        for _ in range(4):
            before = self.state
            v_t, w_t = self._targets(t, pose)
            if self.state is before:
                break
        if self.state in MOVING and self._supervise(t, pose):
            return WheelCommand(0.0, 0.0, 0.0, 0.0, True)
        # keep the targets inside the wheel limit before limiting, so that the final
        # wheel clamp never cuts a ramp short
        half = 0.5 * p.wheel_separation_m
        need = abs(v_t) + abs(w_t) * half
        if need > p.max_wheel_speed_mps:
            k = p.max_wheel_speed_mps / need
            v_t, w_t = v_t * k, w_t * k
        if p.max_jerk_mps3 is not None:
            self.v, self._accel = jerk_limit(
                self.v, self._accel, v_t, p.max_accel_mps2, p.max_jerk_mps3, dt_s
            )
        else:
            self.v = rate_limit(self.v, v_t, p.max_accel_mps2, dt_s)
        self.omega = rate_limit(self.omega, w_t, p.max_angular_accel_radps2, dt_s)
        if self.state is State.STOPPING and self.v == 0.0 and self.omega == 0.0:
            self._enter(Event.AT_REST, t, pose)
        vl, vr = wheel_speeds(self.v, self.omega, p.wheel_separation_m)
        vl, vr = vl * p.wheel_gain_left, vr * p.wheel_gain_right
        vl, vr, _ = scale_to_wheel_limit(vl, vr, p.max_wheel_speed_mps)
        zero = self.v == 0.0 and self.omega == 0.0
        return WheelCommand(self.v, self.omega, vl, vr, zero)

    def _targets(self, t: float, pose: Pose) -> tuple[float, float]:
        """Target body speeds for the current phase; may advance the phase."""
        st = self.state
        if st not in MOVING or self.goal is None:
            return 0.0, 0.0
        p = self.p
        g = self.goal
        dx, dy = g.x - pose.x, g.y - pose.y
        dist = math.hypot(dx, dy)
        if st is State.ROTATE_TO_TARGET:
            if dist <= p.position_tolerance_m:
                self._enter(Event.AT_TARGET, t, pose)
                return 0.0, 0.0
            want = math.atan2(dy, dx) + (math.pi if self.reverse else 0.0)
            err = wrap_angle(want - pose.theta)
            if abs(err) <= p.heading_tolerance_rad:
                if abs(self.omega) <= p.creep_radps + 1e-9:
                    self._enter(Event.ALIGNED, t, pose)
                return 0.0, 0.0
            return 0.0, self._turn(err)
        if st is State.ROTATE_TO_HEADING:
            err = wrap_angle(g.theta - pose.theta)
            if abs(err) <= p.heading_tolerance_rad:
                if abs(self.omega) <= p.creep_radps + 1e-9 and abs(self.v) <= p.creep_mps + 1e-9:
                    if dist <= p.drift_factor * p.position_tolerance_m:
                        self._arrived(t, pose)
                    else:  # coasted or slipped off the target since: approach again
                        self._replan(t, pose, p.max_replans)
                return 0.0, 0.0
            return 0.0, self._turn(err)
        # DRIVE: hold the line from the phase's start to the target
        ph = self._phase
        assert ph is not None
        sx, sy = ph.start_xy
        lx, ly = g.x - sx, g.y - sy
        length = math.hypot(lx, ly)
        if length < 1e-9:
            ux, uy = (
                (dx / dist, dy / dist) if dist > 0 else (math.cos(pose.theta), math.sin(pose.theta))
            )
        else:
            ux, uy = lx / length, ly / length
        remaining = dx * ux + dy * uy
        cross = (pose.x - sx) * uy - (pose.y - sy) * ux  # > 0: right of the line
        sgn = -1.0 if self.reverse else 1.0
        travel = pose.theta + (math.pi if self.reverse else 0.0)
        e_head = wrap_angle(math.atan2(uy, ux) - travel)
        if remaining <= p.position_tolerance_m * 0.5 or dist <= p.position_tolerance_m * 0.5:
            if abs(self.v) <= p.creep_mps + 1e-9:
                if dist <= p.position_tolerance_m:
                    self._enter(Event.AT_TARGET, t, pose)
                else:  # past the target (latency, slip) or beside it: approach again
                    self._replan(t, pose, p.max_replans)
            return 0.0, 0.0
        if abs(e_head) > p.realign_rad:
            self._enter(Event.MISALIGNED, t, pose)
            return 0.0, 0.0
        brake = p.brake_fraction * p.max_accel_mps2
        # a jerk limit ramps the braking up over brake/jerk seconds: about half of that is
        # travelled at full speed, so it counts as latency
        lag = p.lag_s + (0.0 if p.max_jerk_mps3 is None else 0.5 * brake / p.max_jerk_mps3)
        d_eff = max(0.0, remaining - p.position_tolerance_m * 0.25 - abs(self.v) * lag)
        speed = min(p.v_ahead_mps, stopping_speed(d_eff, brake))
        speed = max(speed, p.creep_mps)
        w_corr = p.k_heading * e_head + p.k_cross * cross * (abs(self.v) / p.v_ahead_mps)
        w_max = 0.5 * p.omega_max_radps
        return sgn * speed, clamp(w_corr, -w_max, w_max)

    def _turn(self, err: float) -> float:
        """Turn-rate target for a heading error: brake to stop on it, never below creep."""
        p = self.p
        a = abs(err) - p.heading_tolerance_rad * 0.25 - abs(self.omega) * p.lag_s
        rate = min(
            p.omega_max_radps,
            stopping_speed(max(a, 0.0), p.brake_fraction * p.max_angular_accel_radps2),
        )
        return math.copysign(max(rate, p.creep_radps), err)

    def _supervise(self, t: float, pose: Pose) -> bool:
        """Stall (no progress for stall_timeout_s) and phase timeout: TIMEOUT faults.

        Returns True when it faulted."""
        ph = self._phase
        if ph is None or self.goal is None:
            return False
        p = self.p
        g = self.goal
        if ph.state is State.DRIVE:
            metric, eps = math.hypot(g.x - pose.x, g.y - pose.y), p.stall_progress_m
        elif ph.state is State.ROTATE_TO_TARGET:
            want = math.atan2(g.y - pose.y, g.x - pose.x) + (math.pi if self.reverse else 0.0)
            metric, eps = abs(wrap_angle(want - pose.theta)), p.stall_progress_rad
        else:
            metric, eps = abs(wrap_angle(g.theta - pose.theta)), p.stall_progress_rad
        if metric < ph.best - eps or math.isinf(ph.best):
            ph.best, ph.best_t = metric, t
        if t - ph.best_t > p.stall_timeout_s or t - ph.started_t > p.phase_timeout_s:
            self.fault(Fault.TIMEOUT, t, pose)
            return True
        return False
