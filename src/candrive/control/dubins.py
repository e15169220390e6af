"""Shortest forward paths of arcs and straights: Dubins paths (pure, deterministic).

For a vehicle that only drives forward with turning radius at least ``r``, the shortest
path between two poses is one of six words — LSL, RSR, LSR, RSL, RLR, LRL — of at most
three segments (Dubins 1957; closed forms after Shkel & Lumelsky 2001).  Lengths are
computed in units of ``r`` and scaled.  L turns counter-clockwise (left), R clockwise.

A Dubins path jumps in curvature between segments (0 ↔ ±1/r).  A rate-limited
articulation joint cannot follow such a jump; candrive absorbs it twice over: the
planning radius carries a margin over the machine's minimum radius, so the follower has
curvature headroom to catch up, and the follower (pure pursuit) looks ahead, so it starts
turning before the segment boundary and never demands the step itself.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from candrive.kinematics import Pose, arc_delta, wrap_angle

__all__ = ["TWO_PI", "WORDS", "DubinsPath", "candidates", "shortest"]

TWO_PI = 2.0 * math.pi
WORDS = ("LSL", "RSR", "LSR", "RSL", "RLR", "LRL")


def _mod2pi(a: float) -> float:
    r = math.fmod(a, TWO_PI)
    return r + TWO_PI if r < 0 else r


@dataclass(frozen=True, slots=True)
class DubinsPath:
    """A planned path: the start pose, radius, word and segment lengths (metres)."""

    start: Pose
    radius_m: float
    word: str  # one letter per segment: L, R or S
    lengths_m: tuple[float, ...]

    @property
    def length_m(self) -> float:
        return sum(self.lengths_m)

    def sample(self, step_m: float) -> npt.NDArray[np.float64]:
        """Points along the path every ``step_m`` (and the end): columns s, x, y, θ, κ."""
        rows: list[tuple[float, float, float, float, float]] = []
        x, y, th = self.start
        s0 = 0.0
        for seg, length in zip(self.word, self.lengths_m, strict=True):
            k = {"L": 1.0 / self.radius_m, "R": -1.0 / self.radius_m, "S": 0.0}[seg]
            n = max(1, math.ceil(length / step_m))
            for i in range(n):
                d = length * i / n
                rows.append((s0 + d, *_advance(x, y, th, k, d), k))
            x, y, th = _advance(x, y, th, k, length)
            s0 += length
        rows.append((s0, x, y, th, 0.0))
        return np.array(rows, dtype=np.float64)

    def end(self) -> Pose:
        x, y, th = self.start
        for seg, length in zip(self.word, self.lengths_m, strict=True):
            k = {"L": 1.0 / self.radius_m, "R": -1.0 / self.radius_m, "S": 0.0}[seg]
            x, y, th = _advance(x, y, th, k, length)
        return Pose(x, y, wrap_angle(th))


def _advance(x: float, y: float, th: float, kappa: float, d: float) -> tuple[float, float, float]:
    """Move ``d`` along a segment of curvature ``kappa``: the one arc step, :func:`arc_delta`."""
    dth = kappa * d
    dx, dy = arc_delta(d, th, dth)
    return x + dx, y + dy, th + dth


def _words(alpha: float, beta: float, d: float) -> dict[str, tuple[float, float, float]]:
    """Normalized segment lengths (t, p, q) of every feasible word (Shkel & Lumelsky).

    Written without cancellation, so poses nanometres apart get the straight between
    them, not a zero path: ``2 − 2cos(α − β)`` as ``4sin²((α − β)/2)``, which keeps d²;
    and the CCC words' middle arc from the squared straights of RSR and LSL,
    cos p = 1 − p²/8, as p = 2π − 2·asin(√p² / 4) (an acos near 1 rounds p to 0 there).
    """
    sa, ca, sb, cb = math.sin(alpha), math.cos(alpha), math.sin(beta), math.cos(beta)
    h = 4.0 * math.sin((alpha - beta) / 2.0) ** 2  # = 2 − 2cos(α − β), without cancelling
    out: dict[str, tuple[float, float, float]] = {}
    p2_lsl = d * d + h + 2 * d * (sa - sb)
    if p2_lsl >= 0:
        tmp = math.atan2(cb - ca, d + sa - sb)
        out["LSL"] = (_mod2pi(-alpha + tmp), math.sqrt(p2_lsl), _mod2pi(beta - tmp))
    p2_rsr = d * d + h + 2 * d * (sb - sa)
    if p2_rsr >= 0:
        tmp = math.atan2(ca - cb, d - sa + sb)
        out["RSR"] = (_mod2pi(alpha - tmp), math.sqrt(p2_rsr), _mod2pi(-beta + tmp))
    p2 = d * d - h + 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(-ca - cb, d + sa + sb) - math.atan2(-2.0, p)
        out["LSR"] = (_mod2pi(-alpha + tmp), p, _mod2pi(-_mod2pi(beta) + tmp))
    p2 = d * d - h - 2 * d * (sa + sb)
    if p2 >= 0:
        p = math.sqrt(p2)
        tmp = math.atan2(ca + cb, d - sa - sb) - math.atan2(2.0, p)
        out["RSL"] = (_mod2pi(alpha - tmp), p, _mod2pi(beta - tmp))
    if 0 <= p2_rsr <= 16:  # |cos p| <= 1
        p = TWO_PI - 2.0 * math.asin(math.sqrt(p2_rsr) / 4.0)
        t = _mod2pi(alpha - math.atan2(ca - cb, d - sa + sb) + p / 2.0)
        out["RLR"] = (t, p, _mod2pi(alpha - beta - t + p))
    if 0 <= p2_lsl <= 16:  # |cos p| <= 1
        p = TWO_PI - 2.0 * math.asin(math.sqrt(p2_lsl) / 4.0)
        t = _mod2pi(-alpha - math.atan2(ca - cb, d + sa - sb) + p / 2.0)
        out["LRL"] = (t, p, _mod2pi(_mod2pi(beta) - alpha - t + p))
    return out


def candidates(start: Pose, goal: Pose, radius_m: float) -> list[DubinsPath]:
    """Every feasible word from ``start`` to ``goal``, shortest first."""
    dx, dy = goal.x - start.x, goal.y - start.y
    d = math.hypot(dx, dy) / radius_m
    th = math.atan2(dy, dx) if d > 0 else 0.0
    alpha = _mod2pi(start.theta - th)
    beta = _mod2pi(goal.theta - th)
    paths = []
    for word, (t, p, q) in _words(alpha, beta, d).items():
        paths.append(DubinsPath(start, radius_m, word, (t * radius_m, p * radius_m, q * radius_m)))
    paths.sort(key=lambda pth: (pth.length_m, WORDS.index(pth.word)))
    return paths


def shortest(start: Pose, goal: Pose, radius_m: float) -> DubinsPath:
    """The shortest forward path with turning radius ``radius_m`` (exact; deterministic)."""
    for path in candidates(start, goal, radius_m):
        end = path.end()
        # guard against the closed forms' rounding at degenerate geometry
        if (
            math.hypot(end.x - goal.x, end.y - goal.y) < 1e-6 * max(1.0, radius_m)
            and abs(wrap_angle(end.theta - goal.theta)) < 1e-6
        ):
            return path
    raise ValueError("no Dubins path found")  # pragma: no cover - some word always exists
