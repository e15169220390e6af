"""Odometry cost: per-frame update (µs) and batch throughput, beside a plain-Python loop.

.venv/bin/python bench/bench_odometry.py [--frames 1000000]
"""

from __future__ import annotations

import argparse
import math
import time

import _common  # noqa: F401  (puts the repo on sys.path)
import numpy as np

from candrive.odometry import ArticulatedGeometry, ArticulatedOdometry, DiffGeometry, DiffOdometry


def frames(n: int) -> tuple[list[int], list[int], list[int]]:
    rng = np.random.default_rng(1)
    inc = rng.integers(-90, 91, size=(n, 2))
    cum = np.cumsum(inc, axis=0) + (2**31 - 10_000)
    cum = (cum + 2**31) % 2**32 - 2**31  # as the bus carries them: wrapped, signed
    t = (np.arange(n) * 10_000).tolist()
    return t, cum[:, 0].tolist(), cum[:, 1].tolist()


def plain_python(t: list[int], left: list[int], right: list[int]) -> tuple[float, float, float]:
    """The textbook loop: wrap, eq. 12–15 in mid-heading form, naive float sums."""
    step, sep = 1e-4, 0.4
    x = y = th = 0.0
    pl, pr = left[0], right[0]
    for a, b in zip(left, right, strict=True):
        nl = (a - pl + 2**31) % 2**32 - 2**31
        nr = (b - pr + 2**31) % 2**32 - 2**31
        pl, pr = a, b
        d = (nl + nr) * step / 2
        dth = (nr - nl) * step / sep
        x += d * math.cos(th + dth / 2)
        y += d * math.sin(th + dth / 2)
        th += dth
    return x, y, th


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1_000_000)
    n = ap.parse_args().frames
    t, left, right = frames(n)
    geom = DiffGeometry(0.4, 1e-4, 1.0)

    t0 = time.perf_counter()
    plain_python(t, left, right)
    tb = time.perf_counter() - t0

    o = DiffOdometry(geom, cycle_us=10_000, feedback_timeout_us=200_000)
    feed = o.feed
    t0 = time.perf_counter()
    for a, b, c in zip(t, left, right, strict=True):
        feed(a, b, c)
    tp = time.perf_counter() - t0

    ta, la, ra = np.array(t), np.array(left), np.array(right)
    best = math.inf
    for _ in range(3):
        ob = DiffOdometry(geom, cycle_us=10_000, feedback_timeout_us=200_000)
        t0 = time.perf_counter()
        ob.feed_batch(ta, la, ra)
        best = min(best, time.perf_counter() - t0)
    d = math.hypot(ob.pose.x - o.pose.x, ob.pose.y - o.pose.y)

    art = ArticulatedOdometry(
        ArticulatedGeometry(1.5, 2.0), speed_scale=0.001, feedback_timeout_us=200_000
    )
    sp = [1000 + (k % 500) for k in range(n)]
    ph = [0.3 * math.sin(k * 1e-3) for k in range(n)]
    t0 = time.perf_counter()
    for a, b, c in zip(t, sp, ph, strict=True):
        art.feed(a, b, c)
    tart = time.perf_counter() - t0

    print(f"frames: {n:,} (differential, 100 Hz, 32-bit counters across the wrap)")
    print(
        f"plain-Python loop (naive sums, no gate):  {tb / n * 1e6:6.3f} µs/frame  "
        f"{n / tb / 1e6:6.3f} M frames/s"
    )
    print(
        f"DiffOdometry.feed (per frame, gated):     {tp / n * 1e6:6.3f} µs/frame  "
        f"{n / tp / 1e6:6.3f} M frames/s"
    )
    print(
        f"DiffOdometry.feed_batch (numpy):          {best / n * 1e6:6.3f} µs/frame  "
        f"{n / best / 1e6:6.3f} M frames/s  ({tb / best:.1f}× the plain loop)"
    )
    print(f"ArticulatedOdometry.feed (per frame):     {tart / n * 1e6:6.3f} µs/frame")
    print(f"batch vs per-frame final pose: {d:.2e} m")


if __name__ == "__main__":
    main()
