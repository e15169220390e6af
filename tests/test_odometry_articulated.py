"""Articulated odometry: zero-order hold, integer distance, gaps, joint-rate correction."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.kinematics import Pose, angle_diff
from candrive.kinematics.articulated import front_radius
from candrive.odometry import ArticulatedGeometry, ArticulatedOdometry, Outcome

A, B = 1.5, 2.0
SPEED_SCALE = 0.001  # m/s per raw unit (MACHINE_STATE.Speed)
JOINT_SCALE = 0.0001  # rad per raw unit


def make(corr: bool = False, start: Pose = Pose(0.0, 0.0, 0.0)) -> ArticulatedOdometry:
    return ArticulatedOdometry(
        ArticulatedGeometry(A, B, corr),
        speed_scale=SPEED_SCALE,
        feedback_timeout_us=200_000,
        start=start,
    )


def test_constant_joint_angle_closes_the_circle() -> None:
    phi_raw = 3000  # 0.3 rad
    phi = phi_raw * JOINT_SCALE
    speed_raw = 2000  # 2 m/s
    rf = front_radius(phi, A, B)
    period_s = 2 * math.pi * rf / 2.0
    o = make(start=Pose(4.0, 5.0, -1.0))
    n = 20_000
    t0 = 1_700_000_000_000_000
    for k in range(n + 1):
        # timestamps in integer µs as a candump -L log has them; the last lands on the period
        t = t0 + round(k * period_s * 1e6 / n)
        o.feed(t, speed_raw, phi)
    total_t = (round(n * period_s * 1e6 / n)) * 1e-6
    assert abs(total_t - period_s) < 1e-6
    # back at the start (up to the < 1 µs rounding of the last timestamp)
    assert math.hypot(o.pose.x - 4.0, o.pose.y - 5.0) < 2.0 * 1e-6
    assert abs(angle_diff(o.pose.theta, -1.0)) < 1e-6
    assert math.isclose(o.distance_m, 2 * math.pi * rf, rel_tol=1e-6)


def test_zero_order_hold_uses_the_previous_sample() -> None:
    o = make()
    o.feed(0, 1000, 0.0)  # 1 m/s straight
    o.feed(100_000, 0, 0.5)  # interval integrated with 1 m/s, φ = 0
    assert math.isclose(o.pose.x, 0.1, abs_tol=1e-15) and o.pose.y == 0 and o.pose.theta == 0
    o.feed(200_000, 0, 0.5)  # speed 0 held: nothing moves
    assert math.isclose(o.pose.x, 0.1, abs_tol=1e-15)


def test_distance_is_integer_raw_times_integer_microseconds() -> None:
    o = make()
    o.feed(0, 1234, 0.0)
    o.feed(17_321, 1234, 0.0)
    assert o.pose.x == (1234 * 17_321) * (SPEED_SCALE * 1e-6)


def test_gap_is_not_integrated_and_time_going_back_is_rejected() -> None:
    o = make()
    o.feed(0, 1000, 0.1)
    assert o.feed(300_000, 1000, 0.1) is Outcome.UPDATE  # gap > 0.2 s
    assert o.stats.gaps == 1 and o.pose == Pose(0.0, 0.0, 0.0)
    assert o.feed(300_000, 1000, 0.1) is Outcome.NON_MONOTONIC
    assert o.feed(310_000, 1000, 0.1) is Outcome.UPDATE
    assert o.pose.x > 0


def test_joint_rate_correction_formula() -> None:
    o = make(corr=True)
    o.feed(0, 1000, 0.1)
    o.feed(20_000, 1000, 0.12)
    ds = 1000 * 20_000 * SPEED_SCALE * 1e-6
    dth = (ds * math.sin(0.1) + B * (0.12 - 0.1)) / (A * math.cos(0.1) + B)
    assert math.isclose(o.pose.theta, dth, rel_tol=1e-15)
    p = make()
    p.feed(0, 1000, 0.1)
    p.feed(20_000, 1000, 0.12)
    assert math.isclose(p.pose.theta, ds * math.sin(0.1) / (A * math.cos(0.1) + B), rel_tol=1e-15)


samples = st.tuples(st.integers(1, 30_000), st.integers(-5000, 5000), st.integers(-14000, 14000))


@settings(max_examples=150)
@given(
    st.lists(samples, min_size=1, max_size=200),
    st.booleans(),
    st.lists(st.integers(1, 50), min_size=1, max_size=5),
    st.integers(0, 10),
)
def test_batch_equals_per_frame(
    rows: list[tuple[int, int, int]], corr: bool, chunks: list[int], nback: int
) -> None:
    t = 1_000_000
    frames = []
    for i, (dt, v, j) in enumerate(rows):
        t += dt if i % 17 != 5 else 300_000  # gaps
        frames.append((t, v, j * JOINT_SCALE))
        if i < nback:
            frames.append((t - 5, v, j * JOINT_SCALE))  # time going back
    ref = make(corr)
    for f in frames:
        ref.feed(*f)
    o = make(corr)
    arr = [np.array(c) for c in zip(*frames, strict=True)]
    i = ci = 0
    while i < len(frames):
        k = chunks[ci % len(chunks)]
        ci += 1
        o.feed_batch(arr[0][i : i + k], arr[1][i : i + k], arr[2][i : i + k])
        i += k
    assert o.stats == ref.stats
    assert abs(o.pose.x - ref.pose.x) <= 1e-9 and abs(o.pose.y - ref.pose.y) <= 1e-9
    assert abs(angle_diff(o.pose.theta, ref.pose.theta)) <= 1e-12
    assert math.isclose(o.distance_m, ref.distance_m, rel_tol=1e-12, abs_tol=1e-12)
