"""Articulated kinematics: seed Appendix 1 and the curvature-form inverse."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from candrive.errors import KinematicsError
from candrive.kinematics import Pose, angle_diff
from candrive.kinematics.articulated import (
    articulated_step,
    articulated_step_batch,
    curvature,
    front_radius,
    joint_angle_for_curvature,
    joint_angle_for_radius,
    max_curvature,
    min_turning_radius,
    rear_radius,
)

A, B, PHI_MAX = 1.5, 2.0, 0.75
phis = st.floats(min_value=-1.5, max_value=1.5)


def test_radii_match_the_seed_formulas() -> None:
    for phi in (0.1, -0.3, 0.75, 1.2):
        rf = (A + B / math.cos(phi)) / math.tan(phi)  # [1]
        rr = (A + B / math.cos(phi)) / math.sin(phi) - B * math.tan(phi)  # [2]
        assert math.isclose(front_radius(phi, A, B), rf, rel_tol=1e-13)
        assert math.isclose(rear_radius(phi, A, B), rr, rel_tol=1e-13)
        # both axles turn about the same ICC: r_f² + a² = r_r² + b² (distances to the joint)
        assert math.isclose(rf**2 + A**2, rr**2 + B**2, rel_tol=1e-12)


def test_straight_is_a_branch_not_a_division_by_zero() -> None:
    assert front_radius(0.0, A, B) == math.inf
    assert rear_radius(0.0, A, B) == math.inf
    assert curvature(0.0, A, B) == 0.0
    q = articulated_step(Pose(1.0, 2.0, 0.5), 2.0, 0.0, 1.5, A, B)
    assert q.theta == 0.5
    assert math.isclose(q.x, 1.0 + 3.0 * math.cos(0.5), abs_tol=1e-15)
    assert joint_angle_for_curvature(0.0, A, B, PHI_MAX) == 0.0
    assert joint_angle_for_radius(math.inf, A, B, PHI_MAX) == 0.0


@pytest.mark.parametrize("phi", [math.pi / 2, -math.pi / 2, 2.0, math.nan])
def test_folded_joint_is_rejected(phi: float) -> None:
    with pytest.raises(KinematicsError):
        front_radius(phi, A, B)
    with pytest.raises(KinematicsError):
        articulated_step(Pose(0, 0, 0), 1.0, phi, 0.1, A, B)


@pytest.mark.parametrize("bad", [0.0, -0.1, math.pi / 2, 2.0])
def test_max_joint_angle_must_be_in_open_interval(bad: float) -> None:
    with pytest.raises(KinematicsError):
        max_curvature(A, B, bad)


@pytest.mark.parametrize("phi", [0.2, -0.4, 0.75])
def test_constant_joint_angle_traces_the_circle(phi: float) -> None:
    v, dt = 1.3, 0.02
    rf = front_radius(phi, A, B)
    period = 2 * math.pi * abs(rf) / v
    n = 10_000
    p = Pose(3.0, -1.0, 0.4)
    icc = (p.x - rf * math.sin(p.theta), p.y + rf * math.cos(p.theta))  # [3]
    for _ in range(n):
        p = articulated_step(p, v, phi, period / n, A, B)
        assert math.isclose(math.hypot(p.x - icc[0], p.y - icc[1]), abs(rf), rel_tol=1e-12)
    assert abs(p.x - 3.0) < 1e-9 and abs(p.y + 1.0) < 1e-9
    assert abs(angle_diff(p.theta, 0.4)) < 1e-12
    del dt


@given(st.floats(min_value=-0.7499, max_value=0.7499))
def test_inverse_round_trip_joint_angle(phi: float) -> None:
    k = curvature(phi, A, B)
    assert abs(joint_angle_for_curvature(k, A, B, PHI_MAX) - phi) <= 1e-12


@given(st.floats(min_value=1.0, max_value=1e6), st.booleans())
def test_inverse_round_trip_radius(r: float, left: bool) -> None:
    r = r if left else -r
    rmin = min_turning_radius(A, B, PHI_MAX)
    phi = joint_angle_for_radius(r, A, B, PHI_MAX)
    if abs(r) >= rmin:
        assert math.isclose(front_radius(phi, A, B), r, rel_tol=1e-12)
    else:  # clamped to the tightest turn
        assert math.isclose(abs(phi), PHI_MAX, rel_tol=1e-12)


@given(
    st.floats(min_value=-1e9, max_value=1e9),
    st.floats(min_value=0.1, max_value=10),
    st.floats(min_value=0.1, max_value=10),
    st.floats(min_value=0.01, max_value=1.57),
)
def test_inverse_is_always_defined_and_bounded(k: float, a: float, b: float, pmax: float) -> None:
    # b > a: without the clamp asin's argument exceeds 1 at large |κ|
    phi = joint_angle_for_curvature(k, a, b, pmax)
    assert abs(phi) <= pmax
    assert math.copysign(1, phi) == math.copysign(1, k) or phi == 0


def test_min_turning_radius() -> None:
    r = min_turning_radius(A, B, PHI_MAX)
    assert math.isclose(r, front_radius(PHI_MAX, A, B), rel_tol=1e-15)
    assert math.isclose(r, (A * math.cos(PHI_MAX) + B) / math.sin(PHI_MAX), rel_tol=1e-15)


@given(
    st.lists(
        st.tuples(st.floats(-5, 5), st.floats(-1.5, 1.5), st.floats(0, 1), st.floats(-20, 20)),
        min_size=1,
        max_size=30,
    )
)
def test_batch_agrees_with_scalar(rows: list[tuple[float, float, float, float]]) -> None:
    v = np.array([r[0] for r in rows])
    ph = np.array([r[1] for r in rows])
    dt = np.array([r[2] for r in rows])
    th = np.array([r[3] for r in rows])
    bx, by, bt = articulated_step_batch(
        np.zeros(len(rows)), np.zeros(len(rows)), th, v, ph, dt, A, B
    )
    for i, (vv, pp, tt, hh) in enumerate(rows):
        q = articulated_step(Pose(0, 0, hh), vv, pp, tt, A, B)
        assert abs(bx[i] - q.x) <= 1e-12 and abs(by[i] - q.y) <= 1e-12
        assert abs(angle_diff(bt[i], q.theta)) <= 1e-12
