"""Dubins paths: reach the goal, are continuous, and are no longer than a brute force."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from candrive.control.dubins import _advance, candidates, shortest
from candrive.kinematics import Pose, angle_diff

coords = st.floats(-30, 30)
angles = st.floats(-math.pi, math.pi)


@settings(max_examples=300)
@given(coords, coords, angles, coords, coords, angles, st.floats(1.0, 10.0))
# found by a CI run: 7 nm behind the goal, the closed forms' 2 − 2cos lost d² and gave the
# zero path (see test_poses_nanometres_apart_get_the_straight_between_them)
@example(-6.9619353811578636e-09, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)
def test_reaches_the_goal_exactly(
    x0: float, y0: float, t0: float, x1: float, y1: float, t1: float, r: float
) -> None:
    a, b = Pose(x0, y0, t0), Pose(x1, y1, t1)
    p = shortest(a, b, r)
    e = p.end()
    assert math.hypot(e.x - b.x, e.y - b.y) < 1e-6 * max(1, r)
    assert abs(angle_diff(e.theta, b.theta)) < 1e-6
    assert all(v >= 0 for v in p.lengths_m)
    assert p.length_m >= math.hypot(x1 - x0, y1 - y0) - 1e-9


@pytest.mark.parametrize("gap_m", [1e-12, 7e-9, 1e-7, 1e-4])
@pytest.mark.parametrize("r", [1.0, 4.0, 10.0])
def test_poses_nanometres_apart_get_the_straight_between_them(gap_m: float, r: float) -> None:
    """A start just behind the goal, same heading: the straight of that length, not the
    zero path that ``2 + d² − 2cos(α − β)`` gave once d² fell below its rounding."""
    for th in (0.0, 1.0, -2.5):
        a = Pose(-gap_m * math.cos(th), -gap_m * math.sin(th), th)
        p = shortest(a, Pose(0.0, 0.0, th), r)
        # femtometres of slack for the start's own rounding; the zero path is far outside
        assert math.isclose(p.length_m, gap_m, rel_tol=1e-6, abs_tol=1e-15 * r), (gap_m, r, th, p)


@settings(max_examples=100)
@given(coords, coords, angles, angles, st.floats(1.0, 8.0))
def test_sampled_path_is_continuous_and_curvature_bounded(
    x1: float, y1: float, t0: float, t1: float, r: float
) -> None:
    p = shortest(Pose(0, 0, t0), Pose(x1, y1, t1), r)
    pts = p.sample(0.05)
    steps = np.hypot(np.diff(pts[:, 1]), np.diff(pts[:, 2]))
    ds = np.diff(pts[:, 0])
    assert np.all(steps <= ds + 1e-9)  # no jumps in position
    assert np.all(np.abs(np.diff(np.unwrap(pts[:, 3]))) <= ds / r + 1e-9)  # heading rate
    assert np.all(np.abs(pts[:, 4]) <= 1 / r + 1e-12)


def brute_force(a: Pose, b: Pose, r: float, n: int = 400) -> float:
    """The shortest 3-segment CSC/CCC path found by a grid search over the first and last
    arc lengths (the middle segment then follows), independent of the closed forms."""
    best = math.inf
    ts = np.linspace(0, 2 * math.pi, n, endpoint=False)
    for w0 in (1, -1):
        for w2 in (1, -1):
            # first arc from a, last arc (run backwards) from b
            for t in ts:
                x, y, th = _advance(a.x, a.y, a.theta, w0 / r, t * r)
                qs = ts
                # positions where the last arc must start, for every q
                bx = b.x - r * w2 * (np.sin(b.theta) - np.sin(b.theta - w2 * qs))
                by = b.y + r * w2 * (np.cos(b.theta) - np.cos(b.theta - w2 * qs))
                bth = b.theta - w2 * qs
                # CSC: a straight from (x, y, th) to (bx, by) with heading th == bth
                dx, dy = bx - x, by - y
                along = dx * np.cos(th) + dy * np.sin(th)
                cross = -dx * np.sin(th) + dy * np.cos(th)
                dh = np.abs((th - bth + np.pi) % (2 * np.pi) - np.pi)
                ok = (along >= -1e-9) & (np.abs(cross) < 0.1 * r) & (dh < 0.03)
                if np.any(ok):
                    lens = t * r + along[ok] + qs[ok] * r
                    best = min(best, float(lens.min()))
    return best


@pytest.mark.slow
def test_length_against_brute_force_on_small_cases() -> None:
    rng = np.random.default_rng(4)
    for _ in range(25):
        a = Pose(0.0, 0.0, float(rng.uniform(-math.pi, math.pi)))
        b = Pose(
            float(rng.uniform(-12, 12)),
            float(rng.uniform(-12, 12)),
            float(rng.uniform(-math.pi, math.pi)),
        )
        r = 3.0
        p = shortest(a, b, r)
        bf = brute_force(a, b, r)
        # the grid only finds CSC words, within its resolution; Dubins is never longer
        assert p.length_m <= bf + 0.1 * r, (a, b, p, bf)
        if p.word[1] == "S":  # the optimum is a CSC word: the grid finds it too
            assert p.length_m >= bf - 0.1 * r, (a, b, p, bf)
        # and every candidate that reaches the goal is at least as long as the shortest
        for c in candidates(a, b, r):
            e = c.end()
            if math.hypot(e.x - b.x, e.y - b.y) < 1e-6 and abs(angle_diff(e.theta, b.theta)) < 1e-6:
                assert c.length_m >= p.length_m - 1e-12


def test_straight_ahead_is_a_straight_line() -> None:
    p = shortest(Pose(0, 0, 0), Pose(20, 0, 0), 5.0)
    assert math.isclose(p.length_m, 20.0, abs_tol=1e-9)
