"""The speed limiter and the go-to-pose state machine on their own (pure)."""

from __future__ import annotations

import math

from hypothesis import given
from hypothesis import strategies as st

from candrive.control.goto_pose import GotoPose
from candrive.control.limits import jerk_limit, rate_limit, scale_to_wheel_limit, stopping_speed
from candrive.control.supervisor import Fault, Goal, State
from candrive.kinematics import Pose
from tests.conftest import diff_params

P = diff_params()


@given(st.floats(-5, 5), st.floats(-5, 5), st.floats(0.01, 10), st.floats(0.001, 0.1))
def test_rate_limit(prev: float, target: float, rate: float, dt: float) -> None:
    v = rate_limit(prev, target, rate, dt)
    assert abs(v - prev) <= rate * dt + 1e-12
    assert min(prev, target) - 1e-12 <= v <= max(prev, target) + 1e-12


@given(st.floats(-2, 2), st.floats(0.1, 2), st.floats(0.5, 20))
def test_jerk_limit_reaches_target_without_overshoot(
    target: float, amax: float, jmax: float
) -> None:
    v, a = 0.0, 0.0
    dt = 0.02
    for _ in range(5000):
        nv, na = jerk_limit(v, a, target, amax, jmax, dt)
        assert abs(na) <= amax + 1e-9
        assert abs(na - a) <= jmax * dt + 1e-9 or nv == target
        assert (target - v) * (target - nv) >= -1e-15  # never past the target
        v, a = nv, na
        if v == target:
            break
    assert abs(v - target) < 1e-6


@given(st.floats(-3, 3), st.floats(-3, 3))
def test_wheel_scaling_keeps_curvature(vl: float, vr: float) -> None:
    a, b, scaled = scale_to_wheel_limit(vl, vr, 1.0)
    assert max(abs(a), abs(b)) <= 1.0 + 1e-12
    assert scaled == (max(abs(vl), abs(vr)) > 1.0)
    assert abs(a * vr - b * vl) <= 1e-9  # same ratio: same curvature


def test_stopping_speed() -> None:
    assert stopping_speed(0.0, 1.0) == 0.0 and stopping_speed(-1.0, 1.0) == 0.0
    assert math.isclose(stopping_speed(2.0, 0.5), math.sqrt(2.0))


def run(ctl: GotoPose, pose: Pose, n: int, dt: float = 0.02) -> Pose:
    """Integrate the controller's own commands perfectly (an ideal plant)."""
    from candrive.kinematics.diff_drive import diff_drive_step

    t = 0.0
    for _ in range(n):
        c = ctl.step(t, pose, dt)
        step = 1e-6
        nl = round(c.v_left_mps * dt / step)
        nr = round(c.v_right_mps * dt / step)
        pose = diff_drive_step(pose, nl, nr, step, ctl.p.wheel_separation_m)
        t += dt
    return pose


def test_rotation_is_skipped_when_aligned_and_the_short_way_round() -> None:
    ctl = GotoPose(p=P)
    ctl.set_goal(Goal(2.0, 0.0, 0.0, (1,)), 0.0, Pose(0, 0, 0))
    ctl.step(0.0, Pose(0, 0, 0), 0.02)
    assert ctl.state is State.DRIVE  # aligned: straight to DRIVE
    ctl2 = GotoPose(p=P)
    ctl2.set_goal(Goal(0.0, -1.0, 0.0, (2,)), 0.0, Pose(0, 0, 3.0))  # bearing −π/2 from 3.0
    c = ctl2.step(0.0, Pose(0, 0, 3.0), 0.02)
    assert ctl2.state is State.ROTATE_TO_TARGET and c.omega_radps > 0  # +1.71 rad, not −4.57


def test_drive_is_skipped_within_position_tolerance() -> None:
    ctl = GotoPose(p=P)
    ctl.set_goal(Goal(0.005, 0.0, 1.0, (3,)), 0.0, Pose(0, 0, 0))
    assert ctl.state is State.ROTATE_TO_HEADING


def test_identical_goal_is_ignored_and_memory_cleared_by_cancel() -> None:
    ctl = GotoPose(p=P)
    g = Goal(1.0, 1.0, 0.0, (1000, 1000, 0))
    assert ctl.set_goal(g, 0.0, Pose(0, 0, 0))
    assert not ctl.set_goal(g, 0.1, Pose(0, 0, 0))
    pose = run(ctl, Pose(0, 0, 0), 2000)
    assert ctl.state is State.ARRIVED and math.hypot(pose.x - 1, pose.y - 1) < 0.01
    assert not ctl.set_goal(g, 50.0, pose)  # the one just reached
    ctl.cancel(50.0, pose)
    assert ctl.set_goal(g, 50.1, pose)


def test_reverse_for_close_targets_behind() -> None:
    p = diff_params(allow_reverse=True)
    ctl = GotoPose(p=p)
    ctl.set_goal(Goal(-0.5, 0.0, 0.0, (1,)), 0.0, Pose(0, 0, 0))
    assert ctl.reverse
    speeds = []
    pose = Pose(0, 0, 0)
    from candrive.kinematics.diff_drive import diff_drive_step

    for k in range(600):
        c = ctl.step(k * 0.02, pose, 0.02)
        speeds.append(c.v_mps)
        pose = diff_drive_step(
            pose, round(c.v_left_mps * 0.02 / 1e-6), round(c.v_right_mps * 0.02 / 1e-6), 1e-6, 0.4
        )
    assert ctl.state is State.ARRIVED
    assert min(speeds) < -0.1 and max(speeds) <= 1e-12  # backwards all the way
    assert abs(pose.x + 0.5) < 0.01 and abs(pose.theta) < 0.011
    far = GotoPose(p=p)
    far.set_goal(Goal(-3.0, 0.0, 0.0, (2,)), 0.0, Pose(0, 0, 0))
    assert not far.reverse  # beyond reverse_max_distance_m: turn around


def test_fault_latches_and_clear_needs_the_cause_gone() -> None:
    ctl = GotoPose(p=P)
    ctl.set_goal(Goal(3.0, 0.0, 0.0, (1,)), 0.0, Pose(0, 0, 0))
    run(ctl, Pose(0, 0, 0), 50)
    assert ctl.v > 0
    ctl.fault(Fault.STALE_FEEDBACK, 1.0, Pose(0, 0, 0), persistent=True)
    c = ctl.step(1.02, Pose(0, 0, 0), 0.02)
    assert c.zero and c.v_left_mps == 0.0 and ctl.state is State.FAULT and ctl.goal is None
    assert not ctl.clear_fault(1.1, Pose(0, 0, 0))  # still stale
    assert not ctl.set_goal(Goal(1, 1, 0, (9,)), 1.2, Pose(0, 0, 0))  # refused in FAULT
    ctl.cause_gone(Fault.STALE_FEEDBACK)
    assert ctl.faults & Fault.STALE_FEEDBACK  # latched until CLEAR_FAULT
    assert ctl.clear_fault(1.3, Pose(0, 0, 0)) and ctl.state is State.IDLE and not ctl.faults


def run_late(
    ctl: GotoPose, pose: Pose, n: int, late: int, dt: float = 0.02
) -> tuple[Pose, Pose, list[float]]:
    """An ideal plant that carries each command out ``late`` ticks after it was formed
    (feedback and command latency far beyond the ``lag_s`` the braking allows for);
    returns the poses the controller was given when its last drive ended and when the
    goal ended, and the commanded body speeds."""
    from collections import deque

    from candrive.kinematics.diff_drive import diff_drive_step

    queue: deque[tuple[float, float]] = deque([(0.0, 0.0)] * late)
    speeds = []
    drive_end = pose
    for k in range(n):
        before = ctl.state
        c = ctl.step(k * dt, pose, dt)
        if before is State.DRIVE and ctl.state is not State.DRIVE:
            drive_end = pose
        if ctl.state in (State.ARRIVED, State.FAULT):
            return drive_end, pose, speeds
        speeds.append(c.v_mps)
        queue.append((c.v_left_mps, c.v_right_mps))
        vl, vr = queue.popleft()
        pose = diff_drive_step(
            pose, round(vl * dt / 1e-6), round(vr * dt / 1e-6), 1e-6, ctl.p.wheel_separation_m
        )
    return drive_end, pose, speeds


def test_a_drive_that_overshoots_is_planned_again_and_arrives_within_the_tolerance() -> None:
    # 0.2 s late: the drive coasts past the target; it must not be called arrived there
    for allow_reverse in (False, True):
        ctl = GotoPose(p=diff_params(allow_reverse=allow_reverse))
        ctl.set_goal(Goal(1.0, 0.0, 0.0, (1,)), 0.0, Pose(0, 0, 0))
        drive_end, pose, speeds = run_late(ctl, Pose(0, 0, 0), 6000, late=10)
        assert ctl.state is State.ARRIVED, (ctl.state, ctl.faults, pose)
        assert 1 <= ctl.replans <= P.max_replans
        states = [b for _, _, b in ctl.transitions]
        i = states.index(State.ROTATE_TO_HEADING)
        assert State.ROTATE_TO_TARGET in states[1:i]  # re-planned before the final rotation
        # the last drive ended within the tolerance; the commands still in flight then
        # (the plant's latency) may carry it on, within the final rotation's margin
        tol = P.position_tolerance_m
        assert math.hypot(drive_end.x - 1.0, drive_end.y) <= tol, drive_end
        assert math.hypot(pose.x - 1.0, pose.y) <= P.drift_factor * tol, pose
        assert (min(speeds) < 0.0) == allow_reverse  # backs up only where allowed


def test_the_final_rotation_re_plans_only_beyond_its_margin() -> None:
    tol = P.position_tolerance_m
    for off, replans in ((0.95 * tol, 0), (1.5 * tol, 0), (2.5 * tol, 1)):
        ctl = GotoPose(p=P)
        ctl.set_goal(Goal(0.95 * tol, 0.0, 1.0, (1,)), 0.0, Pose(0, 0, 0.7))
        assert ctl.state is State.ROTATE_TO_HEADING  # within the tolerance: no drive
        # during the turn the pose moves to ``off`` from the goal (it stays 0.95
        # tolerances away, drifts out, or slips well off)
        t, pose = 0.0, Pose(0.0, 0.0, 0.7)
        while ctl.state is State.ROTATE_TO_HEADING and t < 30.0:
            c = ctl.step(t, pose, 0.02)
            pose = Pose((0.95 * tol - off), 0.0, pose.theta + c.omega_radps * 0.02)
            t += 0.02
        assert ctl.replans == replans, (off, ctl.state)
        assert ctl.state is (State.ARRIVED if replans == 0 else State.ROTATE_TO_TARGET)


def test_a_goal_whose_drive_keeps_ending_out_of_tolerance_is_unreachable() -> None:
    # the pose handed to the controller puts the robot past the target at every stop
    ctl = GotoPose(p=P)
    ctl.set_goal(Goal(1.0, 0.0, 0.0, (1,)), 0.0, Pose(0, 0, 0))
    t, ends = 0.0, 0
    while ctl.state is not State.FAULT and t < 600.0:
        g = ctl.goal
        assert g is not None and ctl.state is not State.ARRIVED
        # facing the target from 5 cm short of it: DRIVE; then at rest 5 cm past it
        face = Pose(g.x - 0.05, 0.0, 0.0) if ends % 2 == 0 else Pose(g.x + 0.05, 0.0, math.pi)
        while ctl.state is not State.DRIVE and ctl.state is not State.FAULT:
            ctl.step(t, face, 0.02)
            t += 0.02
        past = Pose(face.x + 0.1 * math.cos(face.theta), 0.0, face.theta)
        while ctl.state is State.DRIVE:
            ctl.step(t, past, 0.02)
            t += 0.02
        ends += 1
    assert ctl.state is State.FAULT and ctl.faults & Fault.UNREACHABLE
    assert ctl.replans == P.max_replans and ends == P.max_replans + 1
