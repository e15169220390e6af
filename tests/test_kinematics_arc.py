"""The one arc step (``candrive.kinematics.arc``): composition, singular cases, exactness.

Hellström (2011), eq. 12 (and Appendix 1, steps 4-6) rotates the pose about the ICC; the
chord form d·sinc(Δθ/2) along θ + Δθ/2 is the same motion without R.
"""

from __future__ import annotations

import math

import mpmath
import numpy as np
from hypothesis import given
from hypothesis import strategies as st

from candrive.control.dubins import _advance
from candrive.kinematics.arc import (
    arc_delta,
    arc_delta_batch,
    chord_delta,
    chord_delta_batch,
    chord_delta_lattice,
    sinc,
    sinc_batch,
)

lengths = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
headings = st.floats(min_value=-10.0, max_value=10.0, allow_nan=False)
turns = st.floats(min_value=-3.0, max_value=3.0, allow_nan=False)


def rotation_about_icc(d: float, theta: float, dtheta: float) -> tuple[float, float]:
    """Eq. 12 written literally (defined for dtheta != 0), with enough digits that the
    cancellation of the ICC's huge coordinates for a near-straight arc costs nothing."""
    digits = 40 + max(0, int(math.log10(max(abs(d), 1e-300)) - math.log10(abs(dtheta))))
    with mpmath.workdps(digits):
        r = mpmath.mpf(d) / mpmath.mpf(dtheta)  # R = d / Δθ
        th, dth = mpmath.mpf(theta), mpmath.mpf(dtheta)
        icx, icy = -r * mpmath.sin(th), r * mpmath.cos(th)  # the ICC, pose at the origin
        x = mpmath.cos(dth) * (-icx) - mpmath.sin(dth) * (-icy) + icx
        y = mpmath.sin(dth) * (-icx) + mpmath.cos(dth) * (-icy) + icy
        return float(x), float(y)


def tolerance(d: float, theta: float, dtheta: float) -> float:
    """A few ulps of d, plus d times the rounding of the mid-heading θ + Δθ/2."""
    return max(1.0, abs(d)) * (4e-16 + 2.0 * math.ulp(abs(theta) + abs(dtheta)))


@given(lengths, headings, turns)
def test_arc_delta_is_the_rotation_about_the_icc(d: float, theta: float, dtheta: float) -> None:
    dx, dy = arc_delta(d, theta, dtheta)
    if dtheta == 0.0:
        assert (dx, dy) == (d * math.cos(theta), d * math.sin(theta))
        return
    ex, ey = rotation_about_icc(d, theta, dtheta)
    tol = tolerance(d, theta, dtheta)
    assert abs(dx - ex) <= tol and abs(dy - ey) <= tol


@given(lengths, headings)
def test_straight_line(d: float, theta: float) -> None:
    """Δθ = 0 (R = ∞): a straight step of length d along θ, exactly."""
    assert sinc(0.0) == 1.0
    assert arc_delta(d, theta, 0.0) == (d * math.cos(theta), d * math.sin(theta))


@given(headings, turns)
def test_turning_in_place(theta: float, dtheta: float) -> None:
    """d = 0 (R = 0): the position does not move at all, whatever the turn."""
    dx, dy = arc_delta(0.0, theta, dtheta)
    assert dx == 0.0 and dy == 0.0


@given(lengths, headings, st.floats(min_value=-1e-9, max_value=1e-9))
def test_near_straight_arcs_lose_nothing(d: float, theta: float, dtheta: float) -> None:
    """Huge R: no cancellation (the literal eq. 12 loses every digit here)."""
    dx, dy = arc_delta(d, theta, dtheta)
    if dtheta == 0.0:
        return
    ex, ey = rotation_about_icc(d, theta, dtheta)
    tol = tolerance(d, theta, dtheta)
    assert abs(dx - ex) <= tol and abs(dy - ey) <= tol


@given(st.floats(0.1, 20.0), headings, st.floats(-0.5, 0.5), st.floats(0.0, 1.0))
def test_composition(d: float, theta: float, kappa: float, share: float) -> None:
    """Two arcs of one circle are the arc of their summed length (to rounding)."""
    d1 = d * share
    d2 = d - d1
    x1, y1 = arc_delta(d1, theta, kappa * d1)
    x2, y2 = arc_delta(d2, theta + kappa * d1, kappa * d2)
    x, y = arc_delta(d, theta, kappa * d)
    assert math.isclose(x1 + x2, x, rel_tol=0, abs_tol=1e-13 * d)
    assert math.isclose(y1 + y2, y, rel_tol=0, abs_tol=1e-13 * d)


@given(lengths, headings, turns)
def test_reversal_symmetry(d: float, theta: float, dtheta: float) -> None:
    """Driving an arc backwards undoes it: the reverse step from the end pose."""
    dx, dy = arc_delta(d, theta, dtheta)
    bx, by = arc_delta(-d, theta + dtheta, -dtheta)
    assert math.isclose(dx + bx, 0.0, abs_tol=1e-13 * max(1.0, abs(d)))
    assert math.isclose(dy + by, 0.0, abs_tol=1e-13 * max(1.0, abs(d)))


@given(lengths, headings, turns)
def test_the_odometrys_former_inlined_step_is_chord_delta(
    d: float, mid: float, half: float
) -> None:
    """DiffOdometry._emit used to carry this copy; chord_delta gives the same bits."""
    chord = d if half == 0.0 else d * (math.sin(half) / half)
    assert chord_delta(d, mid, half) == (chord * math.cos(mid), chord * math.sin(mid))
    assert chord_delta(d, mid, 0.0) == (d * math.cos(mid), d * math.sin(mid))


@given(st.lists(st.tuples(lengths, headings, turns), min_size=1, max_size=50))
def test_batch_twins(rows: list[tuple[float, float, float]]) -> None:
    d, th, dth = (np.array(c, dtype=np.float64) for c in zip(*rows, strict=True))
    bx, by = arc_delta_batch(d, th, dth)
    cx, cy = chord_delta_batch(d, th + 0.5 * dth, 0.5 * dth)
    assert np.array_equal(bx, cx) and np.array_equal(by, cy)
    for i, (a, b, c) in enumerate(rows):
        sx, sy = arc_delta(a, b, c)
        assert math.isclose(bx[i], sx, rel_tol=1e-15, abs_tol=1e-15 * max(1.0, abs(a)))
        assert math.isclose(by[i], sy, rel_tol=1e-15, abs_tol=1e-15 * max(1.0, abs(a)))
    assert sinc_batch([0.0])[0] == 1.0


@given(
    st.lists(st.tuples(st.integers(-400, 400), st.integers(-300, 300)), min_size=1, max_size=900),
    st.integers(-(10**9), 10**9),
    st.floats(-3.0, 3.0),
)
def test_lattice_twin_has_the_same_bits(
    counts: list[tuple[int, int]], k0: int, theta0: float
) -> None:
    """Angles that are functions of integer counts (the odometry's headings): the
    lattice form gives chord_delta_batch's bits where the mid-headings span few counts,
    and within a few ulps of 1 where they span many (the addition theorems,
    numerics.cos_sin_affine)."""
    mid_k = np.array([k0 + a for a, _ in counts], np.int64)
    half_k = np.array([b for _, b in counts], np.int64)
    d = half_k.astype(np.float64) * 1e-4 + 0.01

    def mid_rad(k: np.ndarray) -> np.ndarray:
        return theta0 + k.astype(np.float64) * 1e-4 / 0.4 * 0.5

    def half_rad(k: np.ndarray) -> np.ndarray:
        return k.astype(np.float64) * 1e-4 / 0.4 * 0.5

    lx, ly = chord_delta_lattice(d, mid_k, half_k, mid_rad, half_rad)
    bx, by = chord_delta_batch(d, mid_rad(mid_k), half_rad(half_k))
    span = int(mid_k.max()) - int(mid_k.min()) + 1
    if 2 * span <= mid_k.shape[0]:
        assert np.array_equal(lx, bx) and np.array_equal(ly, by)
    else:
        tol = np.abs(d) * 8 * np.spacing(1.0)
        assert np.all(np.abs(lx - bx) <= tol) and np.all(np.abs(ly - by) <= tol)


@given(st.floats(-5.0, 5.0), st.floats(-5.0, 5.0), headings, st.floats(-0.5, 0.5), lengths)
def test_dubins_advance_is_the_arc_step(
    x: float, y: float, th: float, kappa: float, d: float
) -> None:
    dx, dy = arc_delta(d, th, kappa * d)
    assert _advance(x, y, th, kappa, d) == (x + dx, y + dy, th + kappa * d)
