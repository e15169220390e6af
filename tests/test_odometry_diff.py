"""Integer-count differential odometry: the contract's update, glitch and wrap rules."""

from __future__ import annotations

import math
import random
from typing import Any

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from candrive.kinematics import Pose, angle_diff
from candrive.odometry import (
    DiffGeometry,
    DiffOdometry,
    Outcome,
    SplitDiffOdometry,
    glitch_limit,
    wrap_increment,
)
from candrive.odometry.common import time_bound_us
from tests.conftest import counter_frames, to_raw

GEOM = DiffGeometry(wheel_separation_m=0.4, meters_per_count=1e-4, max_wheel_speed_mps=1.0)
CYCLE_US = 10_000
TIMEOUT_US = 200_000
# At 1 m/s and 10 ms a wheel moves 100 counts; the gate allows 152.
incs = st.tuples(st.integers(-100, 100), st.integers(-100, 100))


def make(split: bool = False, start: Pose = Pose(0.0, 0.0, 0.0), bits: int = 32) -> Any:
    """The one-message odometry, or (``split``) the one-message-per-wheel one."""
    g = DiffGeometry(GEOM.wheel_separation_m, GEOM.meters_per_count, GEOM.max_wheel_speed_mps, bits)
    cls = SplitDiffOdometry if split else DiffOdometry
    return cls(g, cycle_us=CYCLE_US, feedback_timeout_us=TIMEOUT_US, start=start)


def run(frames: list[tuple[int, int, int]], start: Pose = Pose(0.0, 0.0, 0.0)) -> DiffOdometry:
    o = make(start=start)
    for t, a, b in frames:
        o.feed(t, a, b)
    return o


def close(p: Pose, q: Pose, tol: float = 1e-12) -> bool:
    return (
        abs(p.x - q.x) <= tol and abs(p.y - q.y) <= tol and abs(angle_diff(p.theta, q.theta)) <= tol
    )


def test_limit_formula_is_the_contracts() -> None:
    assert glitch_limit(1.0, 10_000, 10_000, 1e-4) == math.floor(150.00000000000003) + 2
    assert glitch_limit(1.0, 1_000, 10_000, 1e-4) == 152  # max(dt, cycle)
    assert glitch_limit(1.0, 20_000, 10_000, 1e-4) == 302


def test_wrap_increment_both_directions() -> None:
    assert wrap_increment(-(2**31), 2**31 - 1, 32) == 1
    assert wrap_increment(2**31 - 1, -(2**31), 32) == -1
    assert wrap_increment(3, 65530, 16) == 9
    assert wrap_increment(65530, 3, 16) == -9


def test_first_frame_is_the_baseline_update() -> None:
    o = make(start=Pose(1.0, 2.0, 0.5))
    assert o.feed(5, 123, -456) is Outcome.UPDATE
    assert o.stats.updates == 1 and o.pose == Pose(1.0, 2.0, 0.5)
    assert o.feed(10_005, 123 + 50, -456 + 50) is Outcome.UPDATE
    assert o.pose.theta == 0.5


@given(st.lists(incs, min_size=1, max_size=30), st.integers(1, 20))
def test_arc_composition(frames: list[tuple[int, int]], k: int) -> None:
    # k frames of (a, b) end where one frame of (k·a, k·b) ends
    a, b = frames[0]
    many = run(list(counter_frames([(a, b)] * k)))
    one = make()
    one.feed(0, 0, 0)
    one.feed(k * CYCLE_US, k * a, k * b)  # k intervals long, so the gate allows k × the motion
    assert close(many.pose, one.pose, 1e-12)


@given(st.integers(-100, 100), st.integers(1, 300), st.floats(-3, 3))
def test_straight_line_keeps_heading(n: int, k: int, th: float) -> None:
    o = run(list(counter_frames([(n, n)] * k)), Pose(0, 0, th))
    assert o.pose.theta == Pose(0, 0, th).theta or o.pose.theta == math.remainder(th, 2 * math.pi)
    assert math.isclose(math.hypot(*o.pose[:2]), abs(n) * k * 1e-4, abs_tol=1e-12)


@given(st.integers(-100, 100), st.integers(1, 300))
def test_spin_keeps_position(n: int, k: int) -> None:
    o = run(list(counter_frames([(-n, n)] * k)), Pose(3.0, -4.0, 0.0))
    assert (o.pose.x, o.pose.y) == (3.0, -4.0)


@given(st.lists(incs, min_size=1, max_size=60))
def test_reversal_returns_to_start(frames: list[tuple[int, int]]) -> None:
    back = [(-a, -b) for a, b in reversed(frames)]
    o = run(list(counter_frames(frames + back)), Pose(10.0, -3.0, 1.0))
    assert close(o.pose, Pose(10.0, -3.0, 1.0), 1e-12)


@given(st.lists(incs, min_size=1, max_size=60))
def test_wrap_invariance(frames: list[tuple[int, int]]) -> None:
    a = run(list(counter_frames(frames, start=0)))
    b = run(list(counter_frames(frames, start=2**31 - 10)))
    c = run(list(counter_frames(frames, start=-(2**31) + 3)))
    assert a.pose == b.pose == c.pose


def test_unsigned_and_narrow_counters_wrap() -> None:
    frames = [(90, 60)] * 2000
    ref = run(list(counter_frames(frames)))
    o = make(bits=16)
    for t, a, b in counter_frames(frames, start=65000, bits=16, signed=False):
        assert 0 <= a < 65536
        o.feed(t, a, b)
    assert o.pose == ref.pose


@settings(max_examples=100)
@given(st.lists(incs, min_size=2, max_size=200), st.integers(0, 2**31))
def test_batch_equals_per_frame(frames: list[tuple[int, int]], start: int) -> None:
    fr = list(counter_frames(frames, start=start))
    ref = run(fr)
    o = make()
    t, a, b = (np.array(c) for c in zip(*fr, strict=True))
    res = o.feed_batch(t, a, b)
    assert abs(o.pose.x - ref.pose.x) <= 1e-9 and abs(o.pose.y - ref.pose.y) <= 1e-9
    assert o.pose.theta == ref.pose.theta
    assert len(res.t_us) == ref.stats.updates == o.stats.updates
    assert o.velocity() == ref.velocity()  # the same window of exact counts


corrupt = st.integers(1000, 2**31 - 1).map(lambda v: v if v % 2 else -v)


@given(st.lists(incs, min_size=3, max_size=100), st.data())
def test_single_corrupted_frame_costs_nothing(
    frames: list[tuple[int, int]], data: st.DataObject
) -> None:
    fr = list(counter_frames(frames))
    i = data.draw(st.integers(1, len(fr) - 2))  # a corrupted frame with a successor
    bad = data.draw(corrupt)
    side = data.draw(st.integers(0, 2))
    t, a, b = fr[i]
    fr_bad = list(fr)
    fr_bad[i] = (
        t,
        to_raw(a + bad, 32, True) if side != 1 else a,
        to_raw(b + bad, 32, True) if side != 0 else b,
    )
    ref = run(fr[:i] + fr[i + 1 :])  # the good frames alone
    got = run(fr_bad)
    assert got.pose == ref.pose
    assert got.stats.glitches == 1 and got.stats.updates == ref.stats.updates
    # and the batch path agrees
    o = make()
    res = o.feed_batch(*(np.array(c) for c in zip(*fr_bad, strict=True)))
    assert abs(o.pose.x - ref.pose.x) <= 1e-9 and o.pose.theta == ref.pose.theta
    assert int(np.count_nonzero(res.frame_outcomes == 1)) == 1


@given(st.lists(incs, min_size=3, max_size=100), st.data())
def test_counter_reset_costs_exactly_its_own_interval(
    frames: list[tuple[int, int]], data: st.DataObject
) -> None:
    fr = list(counter_frames(frames, start=5_000_000))
    i = data.draw(st.integers(1, len(fr) - 2))
    # the drive resets both counters to a new origin just before frame i
    reset_to = data.draw(st.integers(-1000, 1000))
    t_prev, pl, pr = fr[i - 1]
    t_i, al, ar = fr[i]
    # counters after the reset: frame i reads reset_to + its own interval's motion is lost
    shifted = [
        (t, to_raw(a - al + reset_to, 32, True), to_raw(b - ar + reset_to, 32, True))
        for t, a, b in fr[i:]
    ]
    assume(
        abs(wrap_increment(shifted[0][1], pl, 32)) > 152
        or abs(wrap_increment(shifted[0][2], pr, 32)) > 152
    )
    got = run(fr[:i] + shifted)
    # expected: the same increments, except frame i's own (al−pl, ar−pr), which is lost
    expect = make()
    seq = list(frames)
    seq[i - 1] = (0, 0)
    for t, a, b in counter_frames(seq):
        expect.feed(t, a, b)
    assert close(got.pose, expect.pose, 1e-12)
    assert got.stats.glitches == 1 and got.stats.counter_resets == 1
    del t_prev, t_i


def test_glitch_then_glitch_replaces_candidate() -> None:
    o = make()
    o.feed(0, 0, 0)
    assert o.feed(10_000, 10**6, 0) is Outcome.GLITCH
    assert o.feed(20_000, -(10**6), 0) is Outcome.GLITCH  # implausible against both
    assert o.feed(30_000, 120, 120) is Outcome.UPDATE  # plausible against the old baseline
    assert o.stats.glitches == 2 and o.stats.counter_resets == 0
    assert math.isclose(o.pose.x, 120e-4, abs_tol=1e-15)


def test_non_monotonic_is_rejected_and_never_a_baseline() -> None:
    o = make()
    o.feed(100_000, 0, 0)
    assert o.feed(100_000, 5, 5) is Outcome.NON_MONOTONIC
    assert o.feed(90_000, 5, 5) is Outcome.NON_MONOTONIC
    assert o.feed(110_000, 10, 10) is Outcome.UPDATE
    assert o.stats.non_monotonic == 2
    assert math.isclose(o.pose.x, 10e-4, abs_tol=1e-15)


def test_gap_is_counted_and_still_integrated() -> None:
    o = make()
    o.feed(0, 0, 0)
    o.feed(500_000, 400, 400)  # 0.5 s > 0.2 s timeout; 400 counts ≤ limit over 0.5 s
    assert o.stats.gaps == 1
    assert math.isclose(o.pose.x, 0.04, abs_tol=1e-15)


BOUND_US = time_bound_us(TIMEOUT_US)  # 10 s: the longest plausible interval
# a timestamp's first digit changed (1765… s → 2765… s), a far past one, one just beyond
# the bound, a duplicate of the frame before, one 1 µs before it
ODD_TIMES = st.sampled_from(["future", "past", "beyond", "dup", "before"])


def odd_time(kind: str, t: int, t_before: int) -> int:
    return {
        "future": t + 10**15,
        "past": t - 10**15,
        "beyond": t_before + BOUND_US + 1,
        "dup": t_before,
        "before": t_before - 1,
    }[kind]


def feed_all(o: Any, frames: list[tuple[int, int, int]]) -> list[Outcome]:
    return [o.feed(*f) for f in frames]


def feed_batch_all(o: Any, frames: list[tuple[int, int, int]]) -> list[int]:
    res = o.feed_batch(*(np.array(c, np.int64) for c in zip(*frames, strict=True)))
    return list(res.frame_outcomes.tolist())


@given(st.lists(incs, min_size=3, max_size=100), st.data())
def test_a_single_implausible_timestamp_costs_that_frame_only(
    frames: list[tuple[int, int]], data: st.DataObject
) -> None:
    """One frame stamped far in the future (or past, or a duplicate) is rejected as
    non_monotonic and forgotten when the next frame is plausible: the pose is that of
    the other frames, bit for bit, on both paths, whatever counts it carried."""
    fr = list(counter_frames(frames, start=2**31 - 3000))
    i = data.draw(st.integers(1, len(fr) - 2))
    t, a, b = fr[i]
    t_odd = odd_time(data.draw(ODD_TIMES), t, fr[i - 1][0])
    zero = data.draw(st.booleans())  # counts 0: a jump of ≈ 2**31 counts (−214 748 m)
    bad = [*fr[:i], (t_odd, 0, 0) if zero else (t_odd, a, b), *fr[i + 1 :]]
    ref = run(fr[:i] + fr[i + 1 :])
    got = make()
    outs = feed_all(got, bad)
    assert outs[i] is Outcome.NON_MONOTONIC and outs.count(Outcome.NON_MONOTONIC) == 1
    assert got.pose == ref.pose and got.counts == ref.counts
    assert got.stats.updates == ref.stats.updates and got.stats.glitches == 0
    assert got.stats.gaps == ref.stats.gaps == 0
    b_ = make()
    assert feed_batch_all(b_, bad) == [2 if k == i else 0 for k in range(len(bad))]
    assert b_.stats == got.stats and close(b_.pose, got.pose, 1e-9)


STEPS = st.sampled_from([-10_000_000, -(10**15), 10**15, 30_000_000, BOUND_US + 1])


@given(st.lists(incs, min_size=3, max_size=100), st.data())
def test_a_clock_step_costs_one_frame(frames: list[tuple[int, int]], data: st.DataObject) -> None:
    """Every timestamp from frame i on shifted (the clock stepped back 10 s, or far, or
    forward beyond the bound; or a real silence longer than the bound): frame i is
    lost, frame i+1 integrates the counts across the step (a gap), the rest as before."""
    fr = list(counter_frames(frames, start=-(2**31) + 77))
    i = data.draw(st.integers(1, len(fr) - 2))
    shift = data.draw(STEPS)
    stepped = fr[:i] + [(t + shift, a, b) for t, a, b in fr[i:]]
    ref = run(fr[:i] + fr[i + 1 :])  # frame i dropped, no step
    got = make()
    outs = feed_all(got, stepped)
    assert outs[i] is Outcome.NON_MONOTONIC and outs.count(Outcome.NON_MONOTONIC) == 1
    assert got.pose == ref.pose and got.counts == ref.counts  # counts are absolute
    assert got.stats.updates == ref.stats.updates and got.stats.glitches == 0
    assert got.stats.gaps == 1 and got.last_update_t_us == stepped[-1][0]
    b_ = make()
    assert feed_batch_all(b_, stepped) == [2 if k == i else 0 for k in range(len(stepped))]
    assert b_.stats == got.stats and close(b_.pose, got.pose, 1e-9)
    assert b_.velocity() == got.velocity()


def test_a_clock_step_at_full_speed_keeps_the_count_gate_lenient_once() -> None:
    """Across a backward step the interval is unknown: the count gate allows what the
    bound allows, so two cycles' motion at the top speed is integrated; a corrupted
    count across the step is still a glitch."""
    o = make()
    for k in range(5):
        o.feed(1_000_000 + k * 10_000, k * 100, k * 100)
    assert o.feed(1_050_000 - 10_000_000, 500, 500) is Outcome.NON_MONOTONIC
    assert o.feed(1_060_000 - 10_000_000, 600, 600) is Outcome.UPDATE
    assert o.counts == (600, 600) and o.stats.gaps == 1
    p = make()
    for k in range(5):
        p.feed(1_000_000 + k * 10_000, k * 100, k * 100)
    p.feed(1_050_000 - 10_000_000, 500, 500)
    assert p.feed(1_060_000 - 10_000_000, 600 + 10**7, 600) is Outcome.GLITCH
    assert p.feed(1_070_000 - 10_000_000, 700, 700) is Outcome.UPDATE  # the old baseline's
    assert p.counts == (700, 700) and p.stats.gaps == 1 and p.stats.glitches == 1
    assert p.feed(1_080_000 - 10_000_000, 800, 800) is Outcome.UPDATE
    assert p.stats.gaps == 1


def test_a_far_future_first_frame_costs_a_few_frames_not_the_log() -> None:
    """A baseline stamped far in the future with a garbage count: the next frame is a
    time candidate, the one after it confirms the step, the garbage count is a glitch
    and then a counter reset; from there on every frame integrates."""
    fr = list(counter_frames([(50, 50)] * 20, start=2**31 - 3000))
    o = make()
    outs = feed_all(o, [(fr[0][0] + 10**15, 0, 0), *fr[1:]])
    assert outs[:4] == [
        Outcome.UPDATE,
        Outcome.NON_MONOTONIC,
        Outcome.GLITCH,
        Outcome.UPDATE,
    ]
    assert set(outs[4:]) == {Outcome.UPDATE}
    assert o.counts == (50 * 18, 50 * 18)  # frames 3 (from the candidate) to 20


def test_split_pairing_rule() -> None:
    o = make(split=True)
    assert o.feed_side(0, 1_000, 10) is Outcome.PENDING
    assert o.feed_side(0, 2_000, 11) is Outcome.PENDING  # newer value replaces the older one
    assert o.feed_side(1, 2_500, 20) is Outcome.UPDATE  # the baseline pair
    assert o.stats.updates == 1 and o.last_update_t_us == 2_500
    assert o.feed_side(1, 12_500, 120) is Outcome.PENDING
    assert o.feed_side(1, 22_500, 220) is Outcome.PENDING
    assert o.feed_side(0, 22_000, 211) is Outcome.UPDATE
    assert o.last_update_t_us == 22_500  # the later of the two
    assert math.isclose(o.pose.x, 200e-4, abs_tol=1e-15) and o.pose.theta == 0.0
    # per-side glitch and non-monotonic rules
    assert o.feed_side(0, 22_000, 300) is Outcome.NON_MONOTONIC
    assert o.feed_side(0, 30_000, 10**7) is Outcome.GLITCH
    assert o.feed_side(0, 40_000, 311) is Outcome.PENDING
    assert o.stats.glitches == 1 and o.stats.non_monotonic == 1


@settings(max_examples=60)
@given(st.lists(incs, min_size=2, max_size=80), st.randoms(use_true_random=False))
def test_split_equals_single_message(frames: list[tuple[int, int]], rnd: object) -> None:
    fr = list(counter_frames(frames, start=2**31 - 500))
    ref = run(fr)
    o = make(split=True)
    sides, ts, raws = [], [], []
    for t, a, b in fr:
        order = [(0, a), (1, b)] if rnd.random() < 0.5 else [(1, b), (0, a)]  # type: ignore[attr-defined]
        for k, (side, raw) in enumerate(order):
            sides.append(side)
            ts.append(t + k)
            raws.append(raw)
    for s, t, r in zip(sides, ts, raws, strict=True):
        o.feed_side(s, t, r)
    assert close(o.pose, ref.pose, 1e-12)
    assert o.stats.updates == ref.stats.updates
    b = make(split=True)
    b.feed_split_batch(sides, ts, raws)
    assert abs(b.pose.x - o.pose.x) <= 1e-9 and b.pose.theta == o.pose.theta


def test_set_pose_keeps_baseline_and_heading_is_exact() -> None:
    o = make()
    o.feed(0, 0, 0)
    o.feed(10_000, 100, 140)
    o.set_pose(Pose(5.0, 6.0, 1.0))
    o.feed(20_000, 200, 240)
    assert math.isclose(o.pose.x, 5.0 + 100e-4 * math.cos(1.0), abs_tol=1e-12)
    assert o.pose.theta == 1.0


def test_velocity_is_windowed_and_ignores_jitter() -> None:
    o = make()
    rng = np.random.default_rng(1)
    vs, single = [], []
    prev_t = None
    for k in range(500):
        t = k * 10_000 + int(rng.integers(-2000, 2001))  # ±2 ms jitter on each timestamp
        c = 50 * k  # 0.5 m/s: counts evenly spaced in true time
        o.feed(t, c, c)
        vs.append(o.velocity()[0])
        if prev_t is not None:
            single.append(50e-4 / ((t - prev_t) * 1e-6))
        prev_t = t
    # single-frame differences swing by tens of per cent; the 100 ms window by ≤ 4 ms/100 ms
    assert max(abs(v - 0.5) for v in single) > 0.15
    assert max(abs(v - 0.5) for v in vs[20:]) < 0.5 * 0.045
    assert o.velocity()[1] == 0.0


@pytest.mark.parametrize("bits", [8, 16, 31, 32, 63, 64])
def test_batch_wraps_like_scalar(bits: int) -> None:
    frames = [(3, 2)] * 500
    start = (1 << (bits - 1)) - 600
    fr = list(counter_frames(frames, start=start, bits=bits, signed=True))
    o = make(bits=bits)
    ref = make(bits=bits)
    for f in fr:
        ref.feed(*f)
    o.feed_batch(*(np.array(c) for c in zip(*fr, strict=True)))
    assert o.pose.theta == ref.pose.theta and abs(o.pose.x - ref.pose.x) < 1e-12


@settings(max_examples=150)
@given(
    st.lists(
        st.tuples(
            incs,
            st.sampled_from(
                ["ok"] * 6
                + ["corrupt", "reset", "back", "dup", "gap", "future", "stepback", "silence"]
            ),
        ),
        min_size=2,
        max_size=150,
    ),
    st.lists(st.integers(1, 40), min_size=1, max_size=8),
    st.integers(-(2**31), 2**31 - 1),
)
def test_batch_equals_per_frame_with_faults_and_chunks(
    steps: list[tuple[tuple[int, int], str]], chunks: list[int], start: int
) -> None:
    """Glitches, resets, time going backwards, duplicates, gaps, far-future frames, clock
    steps and silences beyond the time bound, fed in random chunks."""
    fr = []
    t, cl, cr = 0, start, start
    fr.append((t, to_raw(cl, 32, True), to_raw(cr, 32, True)))
    for (a, b), kind in steps:
        t += 10_000
        cl += a
        cr += b
        if kind == "corrupt":
            fr.append((t, to_raw(cl + 777_777, 32, True), to_raw(cr, 32, True)))
            continue
        if kind == "reset":
            cl, cr = a, b
        elif kind == "back":
            fr.append((t - 25_000, to_raw(cl, 32, True), to_raw(cr, 32, True)))
        elif kind == "dup":
            fr.append((t, to_raw(cl, 32, True), to_raw(cr, 32, True)))
        elif kind == "gap":
            t += 300_000
        elif kind == "future":
            fr.append((t + 10**15, 0, 0))
        elif kind == "stepback":
            t -= 10_000_000
        elif kind == "silence":
            t += 30_000_000
        fr.append((t, to_raw(cl, 32, True), to_raw(cr, 32, True)))
    ref = make()
    outs = [ref.feed(*f) for f in fr]
    o = make()
    arr = [np.array(c) for c in zip(*fr, strict=True)]
    i, ci = 0, 0
    rows = 0
    got_outs: list[int] = []
    while i < len(fr):
        k = chunks[ci % len(chunks)]
        ci += 1
        res = o.feed_batch(arr[0][i : i + k], arr[1][i : i + k], arr[2][i : i + k])
        rows += len(res.t_us)
        got_outs.extend(res.frame_outcomes.tolist())
        i += k
    code = {Outcome.UPDATE: 0, Outcome.GLITCH: 1, Outcome.NON_MONOTONIC: 2}
    assert got_outs == [code[x] for x in outs]
    assert rows == ref.stats.updates
    assert o.stats == ref.stats
    assert abs(o.pose.x - ref.pose.x) <= 1e-9 and abs(o.pose.y - ref.pose.y) <= 1e-9
    assert o.pose.theta == ref.pose.theta
    assert o.counts == ref.counts and o.velocity() == ref.velocity()


@st.composite
def split_stream(draw: st.DrawFn) -> list[tuple[int, int, int]]:
    """Two wheels' frames in an irregular order: mostly alternating, with repeats,
    silences, glitches, counter resets, late and duplicate timestamps."""
    n = draw(st.integers(1, 700))
    # a seeded generator, not st.randoms: each of its draws would take Hypothesis's
    # entropy, and 700 frames of them overrun its buffer (HealthCheck.data_too_large)
    rnd = random.Random(draw(st.integers(0, 2**64 - 1)))
    out = []
    t = 1_000_000
    raw = [2**31 - 2_000, 123]
    side = 0
    for _ in range(n):
        r = rnd.random()
        if r < 0.75:
            side ^= 1  # the usual alternation
        elif r < 0.8:
            side = rnd.randrange(2)
        t += rnd.choice((0, 1, 2_500, 5_000, 5_000, 5_000, 30_000))
        if rnd.random() < 0.01:
            t -= 20_000  # back in time
        w = rnd.random()
        if w < 0.004:
            t -= 10_000_000  # the clock steps back 10 s
        elif w < 0.006:
            t += 30_000_000  # a silence longer than the bound (or a step forward)
        tf = t + 10**15 if rnd.random() < 0.005 else t  # one far-future frame
        c = rnd.random()
        if c < 0.01:
            value = raw[side] + rnd.choice((1, -1)) * 10**6  # a glitch, not kept
        elif c < 0.015:
            raw[side] += 10**6  # a counter reset: the new value stays
            value = raw[side]
        else:
            raw[side] += rnd.randrange(-60, 61)
            value = raw[side]
        out.append((side, tf, ((value + 2**31) % 2**32) - 2**31))
    return out


@pytest.mark.slow
@settings(max_examples=120)
@given(split_stream(), st.lists(st.integers(1, 300), min_size=1, max_size=6))
def test_split_batch_gates_as_frame_by_frame(
    frames: list[tuple[int, int, int]], cuts: list[int]
) -> None:
    """The array gate of two-message feedback takes the same frames, pairs them into the
    same updates and reaches the same state as the per-frame gate, across calls."""
    ref = make(split=True)
    ref_t, ref_out = [], []
    for s, t, r in frames:
        outcome = ref.feed_side(s, t, r)
        ref_out.append(outcome)
        if outcome is Outcome.UPDATE:
            ref_t.append(ref.last_update_t_us)
    b = make(split=True)
    got_t: list[int] = []
    got_out: list[int] = []
    i = 0
    k = 0
    while i < len(frames):
        step = cuts[k % len(cuts)] * 3
        k += 1
        part = frames[i : i + step]
        res = b.feed_split_batch([f[0] for f in part], [f[1] for f in part], [f[2] for f in part])
        got_t.extend(res.t_us.tolist())
        got_out.extend(res.frame_outcomes.tolist())
        i += step
    assert got_t == ref_t
    code = {Outcome.GLITCH: 1, Outcome.NON_MONOTONIC: 2}
    assert got_out == [code.get(o, 0) for o in ref_out]
    for name in ("updates", "glitches", "non_monotonic", "counter_resets", "gaps"):
        assert getattr(b.stats, name) == getattr(ref.stats, name), name

    def state(side: object) -> tuple[object, ...]:
        # a pending or candidate time means nothing without its value
        g = side.__getattribute__
        pend = (g("pend_raw"), g("pend_t")) if g("pend_raw") is not None else None
        cand = (g("cand_raw"), g("cand_t")) if g("cand_raw") is not None else None
        return (g("base_raw"), g("base_t"), g("last_t"), pend, cand, g("time_cand"), g("stepped"))

    for sa, sb in zip(ref._sides, b._sides, strict=True):
        assert state(sa) == state(sb)
    assert close(b.pose, ref.pose, 1e-9)


def test_a_64_bit_counter_jumping_by_2_63_is_a_glitch_in_both_batch_gates() -> None:
    """abs(−2**63) is negative in int64: the batch gates compare with ±limit instead, so
    the jump is the glitch the per-frame gate finds (one message and two)."""
    t = [10_000 * k for k in range(1, 12)]
    left = [100 * k for k in range(1, 12)]
    right = [100 * k for k in range(1, 12)]
    left[6] = left[5] - (1 << 63)  # an increment of exactly −2**63 from the frame before
    one, ref = make(bits=64), make(bits=64)
    for a, b, c in zip(t, left, right, strict=True):
        ref.feed(a, b, c)
    res = one.feed_batch(t, left, right)
    assert ref.stats.glitches == one.stats.glitches >= 1
    assert res.t_us.shape[0] == ref.stats.updates and close(one.pose, ref.pose, 1e-9)
    sides, ts, raws = [], [], []
    for a, b, c in zip(t, left, right, strict=True):
        sides += [0, 1]
        ts += [a, a + 1]
        raws += [b, c]
    sides, ts, raws = sides * 8, [x + 200_000 * (k // 22) for k, x in enumerate(ts * 8)], raws * 8
    two, ref2 = make(split=True, bits=64), make(split=True, bits=64)
    for s, a, r in zip(sides, ts, raws, strict=True):
        ref2.feed_side(s, a, r)
    two.feed_split_batch(sides, ts, raws)
    assert ref2.stats.glitches == two.stats.glitches >= 1
    assert two.stats.updates == ref2.stats.updates and close(two.pose, ref2.pose, 1e-9)
