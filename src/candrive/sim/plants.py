"""Plant simulators: the robot's true motion and what its drive electronics report.

Pure truth models, stepped with ``dt`` in simulated time; they know nothing of buses or
DBCs.  The differential plant takes wheel-speed commands and produces integer encoder
counter values; the articulated plant takes a speed and a joint-angle set-point and
produces measured speed and joint angle.  Imperfections are configurable:

* command latency, a first-order wheel (or joint) response with an acceleration (rate)
  limit, and a command watchdog that stops the wheels when commands stop, like real
  drives;
* the systematic errors UMBmark measures — left and right wheel-radius errors and a
  wheelbase error — plus random slip;
* quantization (counters are integers), counters starting near wrap-around, dropped
  feedback frames and timestamp jitter (produced by :meth:`feedback_due`).

The true motion is integrated finely (``step_s``, 1 ms by default), independent of the
feedback rate, with the exact-arc kinematics of :mod:`candrive.kinematics`.
"""

from __future__ import annotations

import math
import random
from collections import deque
from dataclasses import dataclass, field
from typing import Any, Protocol

from candrive.kinematics import Pose, wrap_angle
from candrive.kinematics.arc import arc_delta

__all__ = [
    "ArticulatedPlant",
    "ArticulatedPlantParams",
    "DiffPlant",
    "DiffPlantParams",
    "FeedbackSchedule",
    "RobotGeometry",
    "articulated_plant_params",
    "diff_plant_params",
    "wrap_counter",
]


class RobotGeometry(Protocol):
    """The ``robot.*`` values a plant takes from the config (``config.RobotConfig``)."""

    @property
    def wheel_separation_m(self) -> float: ...
    @property
    def meters_per_count(self) -> float: ...
    @property
    def front_length_m(self) -> float: ...
    @property
    def rear_length_m(self) -> float: ...
    @property
    def max_joint_angle_rad(self) -> float: ...


@dataclass
class FeedbackSchedule:
    """When the drive electronics report: every period, some frames lost, stamps jittered."""

    period_s: float
    drop_prob: float
    jitter_s: float
    rng: random.Random
    next_t: float = 0.0
    sent: int = 0
    dropped: int = 0

    def __post_init__(self) -> None:
        self.next_t = self.period_s

    def behind(self, t: float) -> int:
        """The frames due by ``t`` and not yet sent (a node starved of CPU falls behind
        its schedule; it sends them as soon as it runs again)."""
        if t + 1e-12 < self.next_t:
            return 0
        return int((t + 1e-12 - self.next_t) // self.period_s) + 1

    def due(self, t: float) -> float | None:
        """The reported timestamp if a frame is due and not dropped at ``t``, else None."""
        if t + 1e-12 < self.next_t:
            return None
        self.next_t += self.period_s
        if self.drop_prob and self.rng.random() < self.drop_prob:
            self.dropped += 1
            return None
        self.sent += 1
        return t + (self.rng.uniform(-self.jitter_s, self.jitter_s) if self.jitter_s else 0.0)


class _Reports:
    """What both plants expose of their feedback schedule."""

    schedule: FeedbackSchedule

    @property
    def next_feedback_t(self) -> float:
        return self.schedule.next_t

    @property
    def sent_frames(self) -> int:
        return self.schedule.sent

    @property
    def dropped_frames(self) -> int:
        return self.schedule.dropped

    @property
    def schedules(self) -> tuple[FeedbackSchedule, ...]:
        """Its feedback schedules, one per feedback message cycle."""
        return (self.schedule,)


@dataclass(frozen=True, slots=True)
class DiffPlantParams:
    """A differential robot's truth model; the nominal geometry is the config's
    (``robot.*``, see :func:`diff_plant_params`), the imperfections are the plant's."""

    wheel_separation_m: float  # the nominal l (the controller's), m
    meters_per_count: float  # nominal step, m: the drive turns m/s into counts/s by it
    # each wheel's travel per count before the radius errors (None: meters_per_count);
    # a sim started from a calibrated config is then a robot that config describes exactly
    meters_per_count_left: float | None = None
    meters_per_count_right: float | None = None
    latency_s: float = 0.0  # command → wheels
    tau_s: float = 0.0  # first-order wheel-speed time constant (0: instant)
    max_wheel_accel_mps2: float = math.inf
    radius_error_left: float = 0.0  # true travel = nominal × (1 + error)
    radius_error_right: float = 0.0
    wheelbase_error: float = 0.0  # true l = l × (1 + error)
    slip_std: float = 0.0  # relative random slip per step
    counter_start: int = 0  # counters start here (near 2**31 to test wrap-around)
    counter_bits: int = 32
    counter_signed: bool = True
    watchdog_s: float = 0.25  # wheels stop when no command for this long
    feedback_period_s: float = 0.01
    drop_prob: float = 0.0  # a feedback frame is lost
    jitter_s: float = 0.0  # uniform ± on the reported timestamps
    step_s: float = 0.001
    seed: int = 0


@dataclass
class DiffPlant(_Reports):
    """A differential robot: commands in, true pose and encoder counters out."""

    p: DiffPlantParams
    pose: Pose = Pose(0.0, 0.0, 0.0)
    t: float = 0.0
    wl: float = 0.0  # actual wheel surface speeds (nominal-radius equivalent), m/s
    wr: float = 0.0
    counts_l: float = 0.0  # counts turned since the start (real-valued; reported floored)
    counts_r: float = 0.0
    _queue: deque[tuple[float, float | None, float | None]] = field(default_factory=deque)
    _target: tuple[float, float] = (0.0, 0.0)
    _last_cmd_t: tuple[float, float] = (-math.inf, -math.inf)  # per wheel: (left, right)
    _rng: random.Random = field(default_factory=random.Random)
    path_length_m: float = 0.0
    blocked: bool = False  # the wheels are held (an obstacle, a stalled motor)
    _gain_l: float = 1.0  # true travel per nominal metre of the drive (per-wheel steps)
    _gain_r: float = 1.0

    def __post_init__(self) -> None:
        self._rng = random.Random(self.p.seed)
        p = self.p
        sl, sr = p.meters_per_count_left, p.meters_per_count_right
        self._gain_l = 1.0 if sl is None else sl / p.meters_per_count
        self._gain_r = 1.0 if sr is None else sr / p.meters_per_count
        self.schedule = FeedbackSchedule(
            self.p.feedback_period_s,
            self.p.drop_prob,
            self.p.jitter_s,
            random.Random(self.p.seed + 1),
        )

    def command(self, t: float, v_left_mps: float | None, v_right_mps: float | None) -> None:
        """A wheel-speed command received at ``t``; it takes effect after the latency.
        None: that wheel keeps its last command (a drive with one command message per
        wheel hears one wheel at a time; each wheel's watchdog is its own)."""
        self._queue.append((t + self.p.latency_s, v_left_mps, v_right_mps))
        last_l, last_r = self._last_cmd_t
        self._last_cmd_t = (
            last_l if v_left_mps is None else t,
            last_r if v_right_mps is None else t,
        )

    def advance(self, until_t: float) -> None:
        """Integrate the true motion up to ``until_t`` in steps of ``step_s``."""
        p = self.p
        while self.t < until_t - 1e-12:
            dt = min(p.step_s, until_t - self.t)
            self._step(dt)

    def _step(self, dt: float) -> None:
        self._move(*self._turn_wheels(dt))
        self.t += dt

    def _turn_wheels(self, dt: float) -> tuple[float, float]:
        """The drives over one step: commands taken, each wheel's watchdog, the wheel
        response and the counts; returns each side's nominal travel (m: counts × the
        nominal step), from which :meth:`_move` moves the body."""
        p = self.p
        t = self.t
        q = self._queue
        while q and q[0][0] <= t:
            _, a, b = q.popleft()
            held_l, held_r = self._target
            self._target = (held_l if a is None else a, held_r if b is None else b)
        tl, tr = self._target
        last_l, last_r = self._last_cmd_t
        if t - last_l > p.watchdog_s:
            tl = 0.0  # the drive's own watchdog
        if t - last_r > p.watchdog_s:
            tr = 0.0
        if self.blocked:
            self.wl = self.wr = 0.0
        else:
            self.wl = self._respond(self.wl, tl, dt)
            self.wr = self._respond(self.wr, tr, dt)
        dl_nom = self.wl * dt
        dr_nom = self.wr * dt
        self.counts_l += dl_nom / p.meters_per_count
        self.counts_r += dr_nom / p.meters_per_count
        return dl_nom, dr_nom

    def _rolled(self, dl_nom: float, dr_nom: float) -> tuple[float, float]:
        """Each side's true rolling travel over one step (m): its nominal travel × its
        true step, radius error and random slip."""
        p = self.p
        sl = sr = 1.0
        if p.slip_std:
            sl += self._rng.gauss(0.0, p.slip_std)
            sr += self._rng.gauss(0.0, p.slip_std)
        return (
            dl_nom * self._gain_l * (1.0 + p.radius_error_left) * sl,
            dr_nom * self._gain_r * (1.0 + p.radius_error_right) * sr,
        )

    def _move(self, dl_nom: float, dr_nom: float) -> None:
        """The body's motion over one step from each side's nominal travel: the wheels'
        rolling (:meth:`_rolled`) on an exact arc over the true separation.  A plant
        with the same drives and another body (a skid-steer robot's sliding wheels)
        replaces this."""
        p = self.p
        dl, dr = self._rolled(dl_nom, dr_nom)
        l_true = p.wheel_separation_m * (1.0 + p.wheelbase_error)
        d = 0.5 * (dl + dr)
        dth = (dr - dl) / l_true
        dx, dy = arc_delta(d, self.pose.theta, dth)
        self.pose = Pose(self.pose.x + dx, self.pose.y + dy, wrap_angle(self.pose.theta + dth))
        self.path_length_m += abs(d)

    def _respond(self, actual: float, target: float, dt: float) -> float:
        p = self.p
        want = (
            actual + (target - actual) * (1.0 - math.exp(-dt / p.tau_s)) if p.tau_s > 0 else target
        )
        step = p.max_wheel_accel_mps2 * dt
        return min(max(want, actual - step), actual + step)

    def raw_counts(self) -> tuple[int, int]:
        """The counters as the drive reports them: integers, wrapped to the signal."""
        p = self.p
        return (
            wrap_counter(
                p.counter_start + math.floor(self.counts_l), p.counter_bits, p.counter_signed
            ),
            wrap_counter(
                p.counter_start + math.floor(self.counts_r), p.counter_bits, p.counter_signed
            ),
        )

    def feedback_due(self) -> tuple[float, tuple[int, int]] | None:
        """If a feedback frame is due now: (reported timestamp, raw counts), else None."""
        stamp = self.schedule.due(self.t)
        return None if stamp is None else (stamp, self.raw_counts())


def wrap_counter(v: int, bits: int, signed: bool) -> int:
    """A counter's value as a drive reports it: modulo 2^bits, signed or not."""
    m = 1 << bits
    v %= m
    if signed and v >= m >> 1:
        v -= m
    return v


@dataclass(frozen=True, slots=True)
class ArticulatedPlantParams:
    """An articulated machine's truth model; the geometry is the config's (``robot.*``,
    see :func:`articulated_plant_params`), the actuator and sensor models the plant's."""

    front_length_m: float  # a, m
    rear_length_m: float  # b, m
    max_joint_angle_rad: float
    latency_s: float = 0.0
    tau_speed_s: float = 0.0
    max_accel_mps2: float = math.inf
    tau_joint_s: float = 0.0  # first-order joint actuator
    max_joint_rate_radps: float = math.inf  # and its rate limit
    speed_quantum_mps: float = 0.001  # the measured speed's resolution
    joint_quantum_rad: float = 0.0001
    speed_scale: float = 1.0  # true speed = reported speed × this (what calibration finds)
    watchdog_s: float = 0.25
    feedback_period_s: float = 0.02  # the speed's message (with one message, both values)
    # the joint angle's own message and period; None: it comes with the speed
    joint_feedback_period_s: float | None = None
    drop_prob: float = 0.0
    jitter_s: float = 0.0
    step_s: float = 0.001
    seed: int = 0


@dataclass
class ArticulatedPlant(_Reports):
    """An articulated machine, the truth model of docs/go-to-pose.md ("Joint-rate correction"):

    θ̇_front = (v·sin φ + b·φ̇) / (a·cos φ + b), the front-axle midpoint moving at v.
    A speed set-point and a joint set-point come in (``None`` = HOLD: keep the joint).
    The measurements go out in one message, or with ``joint_feedback_period_s`` in two,
    each on its own schedule (drops and jitter apply to each).
    """

    p: ArticulatedPlantParams
    pose: Pose = Pose(0.0, 0.0, 0.0)
    t: float = 0.0
    v: float = 0.0
    phi: float = 0.0
    _queue: deque[tuple[float, float, float | None]] = field(default_factory=deque)
    _target: tuple[float, float | None] = (0.0, None)
    _last_cmd_t: float = -math.inf
    path_length_m: float = 0.0

    def __post_init__(self) -> None:
        self.schedule = FeedbackSchedule(
            self.p.feedback_period_s,
            self.p.drop_prob,
            self.p.jitter_s,
            random.Random(self.p.seed + 1),
        )
        jp = self.p.joint_feedback_period_s
        self.joint_schedule = (
            None
            if jp is None
            else FeedbackSchedule(
                jp, self.p.drop_prob, self.p.jitter_s, random.Random(self.p.seed + 2)
            )
        )

    @property
    def next_feedback_t(self) -> float:
        js = self.joint_schedule
        return self.schedule.next_t if js is None else min(self.schedule.next_t, js.next_t)

    @property
    def sent_frames(self) -> int:
        js = self.joint_schedule
        return self.schedule.sent + (0 if js is None else js.sent)

    @property
    def dropped_frames(self) -> int:
        js = self.joint_schedule
        return self.schedule.dropped + (0 if js is None else js.dropped)

    @property
    def schedules(self) -> tuple[FeedbackSchedule, ...]:
        js = self.joint_schedule
        return (self.schedule,) if js is None else (self.schedule, js)

    def command(self, t: float, speed_mps: float, joint_rad: float | None) -> None:
        self._queue.append((t + self.p.latency_s, speed_mps, joint_rad))
        self._last_cmd_t = t

    def advance(self, until_t: float) -> None:
        while self.t < until_t - 1e-12:
            self._step(min(self.p.step_s, until_t - self.t))

    def _step(self, dt: float) -> None:
        p = self.p
        q = self._queue
        while q and q[0][0] <= self.t:
            _, sv, sj = q.popleft()
            self._target = (sv, sj)
        tv, tj = self._target
        tv *= p.speed_scale  # the machine holds its reported speed to the set-point
        if self.t - self._last_cmd_t > p.watchdog_s:
            tv, tj = 0.0, None
        want_v = (
            self.v + (tv - self.v) * (1.0 - math.exp(-dt / p.tau_speed_s))
            if p.tau_speed_s > 0
            else tv
        )
        dv = p.max_accel_mps2 * dt
        v_new = min(max(want_v, self.v - dv), self.v + dv)
        if tj is None:
            phi_new = self.phi
        else:
            tj = min(max(tj, -p.max_joint_angle_rad), p.max_joint_angle_rad)
            want = (
                self.phi + (tj - self.phi) * (1.0 - math.exp(-dt / p.tau_joint_s))
                if p.tau_joint_s > 0
                else tj
            )
            dj = p.max_joint_rate_radps * dt
            phi_new = min(max(want, self.phi - dj), self.phi + dj)
        a, b = p.front_length_m, p.rear_length_m
        phi_mid = 0.5 * (self.phi + phi_new)
        v_mid = 0.5 * (self.v + v_new)
        ds = v_mid * dt
        dth = (ds * math.sin(phi_mid) + b * (phi_new - self.phi)) / (a * math.cos(phi_mid) + b)
        dx, dy = arc_delta(ds, self.pose.theta, dth)
        self.pose = Pose(self.pose.x + dx, self.pose.y + dy, wrap_angle(self.pose.theta + dth))
        self.path_length_m += abs(ds)
        self.v, self.phi = v_new, phi_new
        self.t += dt

    def measured(self) -> tuple[float, float]:
        """(speed, joint angle) as the machine reports them, quantized."""
        p = self.p
        return (
            round(self.v / p.speed_scale / p.speed_quantum_mps) * p.speed_quantum_mps,
            round(self.phi / p.joint_quantum_rad) * p.joint_quantum_rad,
        )

    def feedback_due(self) -> tuple[float, tuple[float | None, float | None]] | None:
        """If a feedback frame is due now: (reported timestamp, measurements), else None.
        With two messages one of the measurements is None (not in this message); when
        both are due, the speed's comes first and the joint angle's at the next call."""
        stamp = self.schedule.due(self.t)
        js = self.joint_schedule
        if js is None:
            return None if stamp is None else (stamp, self.measured())
        v, j = self.measured()
        if stamp is not None:
            return stamp, (v, None)
        stamp = js.due(self.t)
        return None if stamp is None else (stamp, (None, j))


def diff_plant_params(robot: RobotGeometry, **plant: Any) -> DiffPlantParams:
    """A differential plant with the config's nominal geometry (``robot.*``)."""
    return DiffPlantParams(
        wheel_separation_m=robot.wheel_separation_m,
        meters_per_count=robot.meters_per_count,
        **plant,
    )


def articulated_plant_params(robot: RobotGeometry, **plant: Any) -> ArticulatedPlantParams:
    """An articulated plant with the config's geometry (``robot.*``)."""
    return ArticulatedPlantParams(
        front_length_m=robot.front_length_m,
        rear_length_m=robot.rear_length_m,
        max_joint_angle_rad=robot.max_joint_angle_rad,
        **plant,
    )
