"""Go-to-pose for the articulated machine: plan a Dubins path, follow it, stop on the goal.

Theory of operation
-------------------
An articulated machine cannot turn in place, so Hellström (2011)'s rotate → drive → rotate does
not apply.  On a goal the machine plans the shortest forward path of arcs and straights
(:mod:`candrive.control.dubins`) with a planning radius of ``radius_margin`` over the
minimum turning radius r_f(φ_max), and enters FOLLOW_PATH:

* **Tracking.** The reference point is the front-axle midpoint (Hellström (2011),
  Appendix 1).  The wanted curvature is the path's own curvature, previewed by the
  joint's lag, plus feedback on the lateral and heading errors in the path frame
  (κ = κ_path − k_y·e_y − k_θ·e_θ; in arc length this is a critically damped
  second-order error dynamics).  This is pure
  pursuit's geometry made exact on arcs: pure pursuit alone cuts every arc by ≈ L²/2R.
* **Joint.** κ becomes a joint set-point through the inverse kinematics
  (:func:`~candrive.kinematics.articulated.joint_angle_for_curvature`, clamped to
  ±φ_max), rate limited to ``robot.max_joint_rate_radps``.
* **Speed.** v = min(v_ahead, √(2·a·remaining)) within the acceleration limit, reduced
  while the measured joint lags its set-point so the machine does not run wide.
* **Curvature jumps.** A Dubins path steps between 0 and ±1/R where a rate-limited joint
  cannot; the margin on the planning radius leaves curvature headroom for the feedback,
  the preview starts turning early, and the lag slow-down buys time, so the follower
  absorbs the step instead of planning transition curves.
* **Re-planning.** A lateral error beyond ``replan_error_m`` re-plans from the current
  pose.  At the end of the path the goal is ARRIVED when inside both tolerances; if not,
  it re-plans, at most ``max_replans`` times, after which the goal is UNREACHABLE (a
  fault), never chased forever.
* **Reverse.** This follower drives forward only; ``control.allow_reverse`` is not used
  by the articulated machine (Reeds–Shepp paths with cusps are not implemented).

Supervision is the differential machine's (:class:`Supervisor`).  The zero command is
speed 0 with the joint held (HOLD): on a fault at once; on CANCEL after decelerating
within the limits, keeping the joint where it was commanded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt

from candrive.control.dubins import DubinsPath, shortest
from candrive.control.limits import clamp, rate_limit, stopping_speed
from candrive.control.supervisor import MOVING, Event, Fault, Goal, State, Supervisor
from candrive.kinematics import Pose, wrap_angle
from candrive.kinematics.articulated import joint_angle_for_curvature, min_turning_radius

__all__ = ["APPROACH_DETOUR", "ArticulatedParams", "MachineCommand", "PathFollower"]


@dataclass(frozen=True, slots=True)
class ArticulatedParams:
    """Controller parameters: the config's ``robot.*`` and ``control.*`` values (no
    defaults here: the config dataclasses declare them,
    :func:`candrive.kinds.articulated.controller_params` copies them over), plus tuning
    with defaults."""

    front_length_m: float  # robot.*: a, m
    rear_length_m: float  # b, m
    max_joint_angle_rad: float
    max_joint_rate_radps: float
    max_speed_mps: float
    v_ahead_mps: float  # control.*
    max_accel_mps2: float
    position_tolerance_m: float
    heading_tolerance_rad: float
    stall_timeout_s: float
    phase_timeout_s: float
    # tuning (not in the config)
    radius_margin: float = 0.3  # planning radius = r_min × (1 + margin)
    k_lateral: float = 1.0  # 1/m² (ω_n = 1 /m in arc length)
    k_heading: float = 2.0  # 1/m (critically damped with k_lateral)
    preview_s: float = 0.5  # look ahead on the path's curvature by v × this
    lag_slowdown_rad: float = 0.25  # full speed only while the joint lags less than this
    min_speed_fraction: float = 0.3
    brake_fraction: float = 0.8
    creep_mps: float = 0.05
    replan_error_m: float = 1.5
    max_replans: int = 3
    sample_step_m: float = 0.05
    steer_speed_mps: float = 0.2  # below this the joint rate is scaled down with speed
    approach_m: float = 6.0  # the path ends with a straight this long
    # robot.speed_scale (calibration): true speed = reported speed × speed_scale; the
    # machine holds its reported speed to the set-point, so the set-point is v / scale
    speed_scale: float = 1.0

    @property
    def planning_radius_m(self) -> float:
        r_min = min_turning_radius(
            self.front_length_m, self.rear_length_m, self.max_joint_angle_rad
        )
        return r_min * (1.0 + self.radius_margin)


APPROACH_DETOUR = 1.25


@dataclass(frozen=True, slots=True)
class MachineCommand:
    """What the articulated controller asks for this tick: speed and joint set-point."""

    speed_mps: float
    joint_rad: float | None  # None: HOLD (keep the joint where it is)
    zero: bool


@dataclass(slots=True)
class PathFollower(Supervisor):
    """The articulated go-to-pose machine (state FOLLOW_PATH while driving)."""

    p: ArticulatedParams = field(kw_only=True)
    joint_cmd: float | None = None
    path: DubinsPath | None = None
    first_plan_length_m: float = 0.0
    _pts: npt.NDArray[np.float64] = field(default_factory=lambda: np.zeros((0, 5)))
    _idx: int = 0
    _kappa: float = 0.0

    def _halt(self) -> None:
        self.v = 0.0

    # ------------------------------------------------------------------ planning
    def _plan(self, pose: Pose) -> None:
        """Dubins to a point ``approach_m`` before the goal, then straight onto it: the
        joint is straight and the errors settled when the machine stops on the goal.

        The joint unwinding at the last curvature step swings the front body (the b·φ̇
        term), an error the follower needs a few metres to take out.  When the full
        approach would make the path more than ``APPROACH_DETOUR`` × the direct one (a
        near goal needing a loop), half of it is used.  A direct path that is one
        straight (a goal straight ahead), or ends with one as long as the approach, is
        used as it is.
        """
        assert self.goal is not None
        g = self.goal
        r = self.p.planning_radius_m
        direct = _trimmed(shortest(pose, Pose(g.x, g.y, g.theta), r))
        full = self.p.approach_m
        tail = _final_straight_m(direct)
        for a in (full, full / 2):
            if tail >= min(a, direct.length_m) - 1e-9:
                self.path = direct  # it ends straight already (or is one straight)
                break
            pre = Pose(g.x - a * math.cos(g.theta), g.y - a * math.sin(g.theta), g.theta)
            via = shortest(pose, pre, r)
            self.path = DubinsPath(via.start, via.radius_m, via.word + "S", (*via.lengths_m, a))
            if self.path.length_m <= APPROACH_DETOUR * direct.length_m:
                break
        assert self.path is not None
        self._pts = self.path.sample(self.p.sample_step_m)
        self._idx = 0

    def _start(self, goal: Goal, t: float, pose: Pose) -> Event:
        self._plan(pose)
        assert self.path is not None
        self.first_plan_length_m = self.path.length_m
        return Event.GOAL_PATH

    # ------------------------------------------------------------------ per tick
    def step(
        self, t: float, pose: Pose, dt_s: float, joint_measured: float | None
    ) -> MachineCommand:
        p = self.p
        if self.state is State.FAULT:
            self.v = 0.0
            return MachineCommand(0.0, None, True)
        if self.state is State.STOPPING:
            self.v = rate_limit(self.v, 0.0, p.max_accel_mps2, dt_s)
            if self.v == 0.0:
                self._enter(Event.AT_REST, t, pose)
                return MachineCommand(0.0, None, True)
            return MachineCommand(self.v / p.speed_scale, self.joint_cmd, False)
        if self.state not in MOVING or self.goal is None:
            self.v = 0.0
            return MachineCommand(0.0, None, True)
        v_t, kappa = self._track(t, pose, joint_measured)
        if self.state is not State.FOLLOW_PATH:  # arrived or faulted while tracking
            self.v = 0.0
            return MachineCommand(0.0, None, True)
        if self._supervise(t, pose):
            return MachineCommand(0.0, None, True)
        self.v = rate_limit(self.v, v_t, p.max_accel_mps2, dt_s)
        want = joint_angle_for_curvature(
            kappa, p.front_length_m, p.rear_length_m, p.max_joint_angle_rad
        )
        prev = (
            self.joint_cmd
            if self.joint_cmd is not None
            else (joint_measured if joint_measured is not None else 0.0)
        )
        # the joint moves only while the machine rolls: steering at a standstill turns the
        # bodies about the joint (the b·φ̇ term) without following any path
        rate = p.max_joint_rate_radps * clamp(abs(self.v) / p.steer_speed_mps, 0.0, 1.0)
        j = rate_limit(prev, want, rate, dt_s)
        self.joint_cmd = clamp(j, -p.max_joint_angle_rad, p.max_joint_angle_rad)
        return MachineCommand(self.v / p.speed_scale, self.joint_cmd, False)

    def _nearest(self, pose: Pose) -> int:
        pts = self._pts
        lo = self._idx
        hi = min(pts.shape[0], lo + 400)  # a 20 m window ahead; progress is monotonic
        seg = pts[lo:hi]
        d2 = (seg[:, 1] - pose.x) ** 2 + (seg[:, 2] - pose.y) ** 2
        self._idx = lo + int(np.argmin(d2))
        return self._idx

    def _track(self, t: float, pose: Pose, joint_measured: float | None) -> tuple[float, float]:
        p = self.p
        g = self.goal
        assert g is not None and self.path is not None
        i = self._nearest(pose)
        pts = self._pts
        s_i, x_i, y_i, th_i, _ = pts[i]
        total = pts[-1, 0]
        # path-frame errors: lateral (left of the path positive) and heading
        e_y = -(pose.x - x_i) * math.sin(th_i) + (pose.y - y_i) * math.cos(th_i)
        e_th = wrap_angle(pose.theta - th_i)
        # past the end: project onto the final heading
        remaining = total - s_i
        if i == pts.shape[0] - 1:
            remaining = (g.x - pose.x) * math.cos(g.theta) + (g.y - pose.y) * math.sin(g.theta)
        dist = math.hypot(g.x - pose.x, g.y - pose.y)
        if remaining <= 0.25 * p.position_tolerance_m:
            # at the end: brake (within the limit) keeping the curvature, then judge
            if self.v == 0.0:
                head = abs(wrap_angle(g.theta - pose.theta))
                if dist <= p.position_tolerance_m and head <= p.heading_tolerance_rad:
                    self._arrived(t, pose)
                else:
                    self._replan(t, pose, p.max_replans)
            return 0.0, self._kappa
        if abs(e_y) > p.replan_error_m:
            self._replan(t, pose, p.max_replans)
            return 0.0, self._kappa
        # curvature: previewed feed-forward plus path-frame feedback
        ahead = p.preview_s * max(abs(self.v), p.creep_mps)
        j = min(pts.shape[0] - 1, i + int(ahead / p.sample_step_m))
        kappa = pts[j, 4] - p.k_lateral * e_y - p.k_heading * e_th
        self._kappa = kappa
        # speed: brake to stop at the end, slow down while the joint lags
        speed = min(
            p.v_ahead_mps,
            p.max_speed_mps,
            stopping_speed(
                max(0.0, remaining - 0.1 * p.position_tolerance_m),
                p.brake_fraction * p.max_accel_mps2,
            ),
        )
        if joint_measured is not None and self.joint_cmd is not None:
            lag = abs(self.joint_cmd - joint_measured)
            speed *= clamp(1.0 - lag / p.lag_slowdown_rad, p.min_speed_fraction, 1.0)
        return max(speed, p.creep_mps), kappa

    def _plan_again(self, pose: Pose) -> None:
        self._plan(pose)

    def _supervise(self, t: float, pose: Pose) -> bool:
        ph = self._phase
        if ph is None or self.goal is None:
            return False
        metric = float(self._pts[-1, 0] - self._pts[self._idx, 0])
        if metric < ph.best - 0.01 or math.isinf(ph.best):
            ph.best, ph.best_t = metric, t
        if t - ph.best_t > self.p.stall_timeout_s or t - ph.started_t > self.p.phase_timeout_s:
            self.fault(Fault.TIMEOUT, t, pose)
            return True
        return False


def _trimmed(path: DubinsPath) -> DubinsPath:
    """The path without its trailing zero-length segments (a goal straight ahead is an
    "LSL" whose arcs have length 0): what it ends with is what it drives last."""
    n = len(path.word)
    while n > 1 and path.lengths_m[n - 1] <= 1e-9 * max(1.0, path.radius_m):
        n -= 1
    return DubinsPath(path.start, path.radius_m, path.word[:n], tuple(path.lengths_m[:n]))


def _final_straight_m(path: DubinsPath) -> float:
    """The length of the straight a (trimmed) path ends with, else 0."""
    return float(path.lengths_m[-1]) if path.word[-1] == "S" else 0.0
