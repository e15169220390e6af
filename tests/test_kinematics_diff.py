"""Differential-drive kinematics: seed eqs. 12–15, scalar and batch."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.kinematics import Pose, angle_diff, wrap_angle, wrap_angle_batch
from candrive.kinematics.diff_drive import (
    body_speeds,
    diff_drive_step,
    diff_drive_step_batch,
    heading_change,
    icc_radius,
    wheel_speeds,
)

STEP = 1e-4
SEP = 0.4
counts = st.integers(min_value=-200_000, max_value=200_000)
angles = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)


def icc_textbook(pose: Pose, n_l: int, n_r: int, step: float, sep: float) -> Pose:
    """Equations 12–15 written literally (defined only for n_l != n_r)."""
    r = sep / 2 * (n_l + n_r) / (n_r - n_l)
    w = (n_r - n_l) * step / sep
    icx, icy = pose.x - r * math.sin(pose.theta), pose.y + r * math.cos(pose.theta)
    x = math.cos(w) * (pose.x - icx) - math.sin(w) * (pose.y - icy) + icx
    y = math.sin(w) * (pose.x - icx) + math.cos(w) * (pose.y - icy) + icy
    return Pose(x, y, pose.theta + w)


def test_wrap_angle_range() -> None:
    for v in (math.pi, -math.pi, 3 * math.pi, -3 * math.pi, 0.0, 1e9, -1e-300, 7.0):
        w = wrap_angle(v)
        assert -math.pi < w <= math.pi
        assert math.isclose(math.cos(w), math.cos(v), abs_tol=1e-6)
    assert wrap_angle(-math.pi) == math.pi
    assert wrap_angle_batch([-math.pi])[0] == math.pi
    assert angle_diff(3.0, -3.0) == wrap_angle(6.0)


@given(st.lists(st.floats(min_value=-1e6, max_value=1e6, allow_nan=False), min_size=1))
def test_wrap_batch_matches_scalar(values: list[float]) -> None:
    b = wrap_angle_batch(values)
    for v, w in zip(values, b.tolist(), strict=True):
        assert -math.pi < w <= math.pi
        assert w == wrap_angle(v)


def test_straight_motion_keeps_heading_exactly() -> None:
    p = Pose(1.0, 2.0, 0.3)
    q = diff_drive_step(p, 12345, 12345, STEP, SEP)
    assert q.theta == wrap_angle(0.3)
    assert icc_radius(5, 5, SEP) == math.inf
    d = 12345 * STEP
    assert math.isclose(q.x, 1.0 + d * math.cos(0.3), rel_tol=0, abs_tol=1e-15)
    assert math.isclose(q.y, 2.0 + d * math.sin(0.3), rel_tol=0, abs_tol=1e-15)


def test_turn_in_place_keeps_position_exactly() -> None:
    p = Pose(1.0, 2.0, 0.3)
    q = diff_drive_step(p, -1000, 1000, STEP, SEP)
    assert (q.x, q.y) == (1.0, 2.0)
    assert icc_radius(-1000, 1000, SEP) == 0.0
    # Equation 14, not the seed's special case 2: left forward, right back turns clockwise.
    assert heading_change(1000, -1000, STEP, SEP) == -2 * 1000 * STEP / SEP
    assert diff_drive_step(Pose(0, 0, 0), 1000, -1000, STEP, SEP).theta < 0


def test_left_turn_is_counter_clockwise_and_matches_icc() -> None:
    p = Pose(0.5, -0.2, 0.7)
    q = diff_drive_step(p, 1000, 3000, STEP, SEP)
    ref = icc_textbook(p, 1000, 3000, STEP, SEP)
    assert q.theta > p.theta
    assert math.isclose(q.x, ref.x, abs_tol=1e-13)
    assert math.isclose(q.y, ref.y, abs_tol=1e-13)
    assert math.isclose(q.theta, wrap_angle(ref.theta), abs_tol=1e-15)


@given(counts, counts, angles)
def test_chord_form_equals_icc_form_where_icc_is_well_conditioned(
    n_l: int, n_r: int, theta: float
) -> None:
    if abs(n_r - n_l) < 1000:
        return  # the ICC form is ill-conditioned there: that is the point of the chord form
    p = Pose(0.0, 0.0, theta)
    q = diff_drive_step(p, n_l, n_r, STEP, SEP)
    ref = icc_textbook(p, n_l, n_r, STEP, SEP)
    assert abs(q.x - ref.x) < 1e-11
    assert abs(q.y - ref.y) < 1e-11


@settings(max_examples=200)
@given(
    st.lists(st.tuples(counts, counts, angles), min_size=1, max_size=40),
    st.floats(min_value=-1e4, max_value=1e4),
)
def test_batch_agrees_with_scalar(frames: list[tuple[int, int, float]], x0: float) -> None:
    nl = np.array([f[0] for f in frames])
    nr = np.array([f[1] for f in frames])
    th = np.array([f[2] for f in frames])
    bx, by, bt = diff_drive_step_batch(
        np.full(len(frames), x0), np.zeros(len(frames)), th, nl, nr, STEP, SEP
    )
    for i, (a, b, t) in enumerate(frames):
        q = diff_drive_step(Pose(x0, 0.0, t), a, b, STEP, SEP)
        assert abs(bx[i] - q.x) <= 1e-12
        assert abs(by[i] - q.y) <= 1e-12
        assert abs(angle_diff(bt[i], q.theta)) <= 1e-12


@given(st.floats(min_value=-2, max_value=2), st.floats(min_value=-5, max_value=5))
def test_wheel_and_body_speeds_are_inverse(v: float, w: float) -> None:
    vl, vr = wheel_speeds(v, w, SEP)
    v2, w2 = body_speeds(vl, vr, SEP)
    assert math.isclose(v2, v, abs_tol=1e-12)
    assert math.isclose(w2, w, abs_tol=1e-12)
