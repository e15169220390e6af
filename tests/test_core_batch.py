"""``DriveCore.receive_many`` (what the daemon does with frames read in one drain) gives
what ``receive`` gives frame by frame: the same counters, classes, controller state and
goal, and the pose and velocity to rounding (the batch path sums the same increments in
vectorized compensated form; the replay tests bound the difference the same way)."""

from __future__ import annotations

import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.codec import Codec
from candrive.config import load_config
from candrive.core import BATCH_MIN, DriveCore
from candrive.frames import Command, OutFrame, RawFrame
from tests.conftest import ROOT

CONFIGS = {
    "differential": load_config(ROOT / "config" / "diffdrive.yaml"),
    "articulated": load_config(ROOT / "config" / "articulated.yaml"),
    # one message per wheel, 24-bit unsigned counters: the pairing rule's batch path
    "split": load_config(ROOT / "tests" / "data" / "exotic.yaml"),
}


def stream(kind: str, seed: int, n: int) -> list[tuple[RawFrame, int]]:
    """Feedback at the cycle with glitches, resets, time going backwards and gaps, and
    among it goals, controls, foreign IDs, short frames and our own outputs."""
    cfg = CONFIGS[kind]
    codec = Codec(cfg)
    rng = random.Random(seed)
    out: list[tuple[RawFrame, int]] = []
    t = 1_000_000
    diff = kind != "articulated"
    mask = (1 << codec.counter_bits) - 1 if diff else 0
    cl = cr = mask - 5_000 if diff else 0
    for _ in range(n):
        t += rng.choice((10_000, 10_000, 10_000, 9_000, 0, -20_000, 300_000))
        r = rng.random()
        if r < 0.8:
            if diff:
                cl += rng.randint(-60, 90)
                cr += rng.randint(-60, 90)
                if rng.random() < 0.03:
                    cl += 100_000  # a glitch or, if it persists, a reset
                frames = codec.encode_counts(cl & mask, cr & mask)
            else:
                frames = codec.encode_machine_state(rng.uniform(-2, 2), rng.uniform(-0.7, 0.7))
        elif r < 0.85:
            frames = codec.encode_goal(rng.uniform(-3, 3), rng.uniform(-3, 3), 0.5)
        elif r < 0.88:
            frames = codec.encode_control(rng.choice(list(Command)))
        elif r < 0.92:
            frames = [OutFrame(0x7A1, b"\x01\x02")]
        elif r < 0.96:
            fid = min(codec.feedback_ids)
            frames = [OutFrame(fid, b"\x01")]  # wrong DLC
        else:
            frames = [OutFrame(codec.command_ids[0], bytes(8))]
        for f in frames:
            out.append((RawFrame(f.arbitration_id, f.data), t))
    return out


def snapshot(core: DriveCore) -> tuple[list[float], tuple[object, ...]]:
    """(the pose, velocity and distance; everything else, compared exactly)."""
    odo = core.ingest.odometry
    p = core.pose
    floats = [p.x, p.y, p.theta, *odo.velocity(), odo.distance_m]
    exact = (
        core.ingest.frames.as_dict(),
        core.has_feedback,
        core.ctl.state,
        core.ctl.goal,
        core.ctl.faults,
        core.counters,
    )
    return floats, exact


def assert_same(a: DriveCore, b: DriveCore) -> None:
    fa, ea = snapshot(a)
    fb, eb = snapshot(b)
    assert ea == eb
    assert all(abs(x - y) <= 1e-9 for x, y in zip(fa, fb, strict=True)), (fa, fb)


@settings(max_examples=30)
@given(seed=st.integers(0, 10_000), kind=st.sampled_from(sorted(CONFIGS)))
def test_receive_many_equals_receive_per_frame(seed: int, kind: str) -> None:
    cfg = CONFIGS[kind]
    frames = stream(kind, seed, 600)
    one = DriveCore(cfg, Codec(cfg))
    many = DriveCore(cfg, Codec(cfg))
    rng = random.Random(seed)
    i = 0
    now = 100.0
    while i < len(frames):
        k = rng.choice((1, 2, BATCH_MIN - 1, BATCH_MIN, 200))  # drains of random sizes
        chunk = frames[i : i + k]
        for f, t in chunk:
            one.receive(f, t, now)
        many.receive_many(chunk, now)
        i += k
        now += 0.01
        one.tick(now)
        many.tick(now)
        assert_same(one, many)


@pytest.mark.parametrize("kind", sorted(CONFIGS))
def test_a_long_drain_goes_through_the_batch_path(kind: str) -> None:
    cfg = CONFIGS[kind]
    codec = Codec(cfg)
    frames = [x for x in stream(kind, 1, 3000) if codec.classify(x[0])[0] == "feedback"]
    core = DriveCore(cfg, Codec(cfg))
    calls = []
    real = core.ingest.feed_feedback_run
    core.ingest.feed_feedback_run = lambda t, p: calls.append(len(t)) or real(t, p)  # type: ignore[method-assign]
    core.receive_many(frames, 1.0)
    assert calls and sum(calls) == len(frames)
