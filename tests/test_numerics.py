"""numerics.py: compensated running totals against exact prefix sums, functions on a
lattice of integers, row gathers."""

from __future__ import annotations

import itertools
import math
import random

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from candrive.numerics import (
    NeumaierSum,
    compensated_cumsum,
    cos_sin_affine,
    on_lattice,
    take_rows,
)


def _exact_prefix(start: float, inc: list[float]) -> list[float]:
    out, acc = [], [start]
    for v in inc:
        acc.append(v)
        out.append(math.fsum(acc))
    return out


@settings(max_examples=60)
@given(
    st.floats(-1e7, 1e7),
    st.lists(st.floats(-1.0, 1.0), max_size=700),
    st.integers(1, 3),
)
def test_running_totals_are_within_a_few_ulps_of_the_exact_ones(
    start: float, inc: list[float], calls: int
) -> None:
    """Far from zero too, and over several calls that carry the accumulator on."""
    acc = NeumaierSum(start)
    got: list[float] = []
    cut = [len(inc) * k // calls for k in range(calls + 1)]
    for a, b in itertools.pairwise(cut):
        got.extend(compensated_cumsum(acc, inc[a:b]).tolist())
    want = _exact_prefix(start, inc)
    assert len(got) == len(want)
    scale = sum(abs(v) for v in inc) + 1.0
    for g, w in zip(got, want, strict=True):
        assert abs(g - w) <= 8 * np.finfo(float).eps * scale + 2 * math.ulp(w)
    assert abs(acc.value - (want[-1] if want else start)) <= 8 * np.finfo(float).eps * scale


def test_a_long_sum_far_from_the_origin_loses_nothing() -> None:
    """10⁶ increments at 10 km: naive summation drifts, this stays at the exact sum."""
    rng = random.Random(2)
    inc = [rng.uniform(-0.01, 0.01) for _ in range(1_000_000)]
    acc = NeumaierSum(10_000.0)
    got = compensated_cumsum(acc, inc)
    exact = math.fsum([10_000.0, *inc])
    assert abs(float(got[-1]) - exact) <= 4 * math.ulp(exact)
    naive = np.cumsum(np.array([10_000.0, *inc]))[-1]
    assert abs(naive - exact) > abs(float(got[-1]) - exact)
    assert compensated_cumsum(acc, []).shape == (0,)


def test_take_rows_is_fancy_indexing() -> None:
    rng = np.random.default_rng(4)
    for width in (8, 16, 64, 12):
        data = rng.integers(0, 256, (300, width), dtype=np.uint8)
        rows = rng.integers(0, 300, 123)
        assert np.array_equal(take_rows(data, rows), data[rows])
        assert np.array_equal(take_rows(data[::2], rows // 2), data[::2][rows // 2])
    assert take_rows(np.zeros((0, 8), np.uint8), np.zeros(0, np.int64)).shape == (0, 8)


def _on_lattice_case(k: np.ndarray) -> None:
    seen: list[int] = []

    def value(x: np.ndarray) -> np.ndarray:
        seen.append(x.shape[0])
        return 0.3 + x.astype(np.float64) * 1.25e-4

    cos_v, sin_v = on_lattice((np.cos, np.sin), k, value)
    direct = 0.3 + k.astype(np.float64) * 1.25e-4
    assert np.array_equal(cos_v, np.cos(direct)) and np.array_equal(sin_v, np.sin(direct))
    span = int(k.max()) - int(k.min()) + 1 if k.shape[0] else 0
    assert seen == [span if 0 < 2 * span <= k.shape[0] else k.shape[0]]


@settings(max_examples=80)
@given(st.lists(st.integers(-(2**40), 2**40), max_size=60), st.integers(0, 2000))
def test_on_lattice_is_the_function_of_every_element(ks: list[int], spread: int) -> None:
    """The same bits as applying the functions elementwise, whether k's range is narrow
    (tabled once per integer, then gathered) or wide (direct)."""
    rng = random.Random(spread)
    narrow = [ks[0] + rng.randrange(spread + 1) for _ in range(3 * len(ks))] if ks else []
    _on_lattice_case(np.array(narrow, np.int64))
    _on_lattice_case(np.array(ks, np.int64))


@settings(max_examples=120)
@given(
    st.integers(-(2**40), 2**40),
    st.integers(0, 2**31),
    st.integers(0, 3000),
    st.floats(-3.0, 3.0),
    st.sampled_from([1.25e-4, 1e-4 / 0.4 * 0.5, 2.5e-7]),
)
def test_cos_sin_affine_is_within_ulps_of_the_direct_functions(
    lo: int, span: int, n: int, theta0: float, slope: float
) -> None:
    """An affine angle's cosine and sine by the addition theorems: within a few ulps of
    cos and sin of the rounded angle itself (here up to 3·10⁸ rad), the same bits where
    the range is narrow (on_lattice), and tables of at most a quarter of its length."""
    rng = np.random.default_rng(span + n)
    k = lo + rng.integers(0, span + 1, n)
    calls: list[int] = []

    def value(x: np.ndarray) -> np.ndarray:
        calls.append(x.shape[0])
        return theta0 + x.astype(np.float64) * slope

    def delta(x: np.ndarray) -> np.ndarray:
        calls.append(x.shape[0])
        return x.astype(np.float64) * slope

    cos_v, sin_v = cos_sin_affine(k, value, delta)
    direct = theta0 + k.astype(np.float64) * slope
    if n and 2 * (int(k.max()) - int(k.min()) + 1) <= n:
        assert np.array_equal(cos_v, np.cos(direct)) and np.array_equal(sin_v, np.sin(direct))
        return
    tol = 4 * np.spacing(1.0)
    assert np.all(np.abs(cos_v - np.cos(direct)) <= tol)
    assert np.all(np.abs(sin_v - np.sin(direct)) <= tol)
    assert sum(calls) <= n + n // 4  # the tables: at most a quarter of the elements


def test_cos_sin_affine_of_a_heading_far_out() -> None:
    """A block of a turning robot's mid-headings near 6·10⁵ rad (10⁵ turns), where one
    ulp of the heading is 1e-10 rad: the cosine and sine are those of the rounded
    heading, a chord of 1 mm within 1e-18 m of the direct form's."""
    step_rad = 1e-4 / 0.4 * 0.5
    k = 4_800_000_000 + np.arange(20_000, dtype=np.int64) * 37
    cos_v, sin_v = cos_sin_affine(k, lambda x: 0.25 + x * step_rad, lambda x: x * step_rad)
    direct = 0.25 + k * step_rad
    assert direct.min() > 5e5 and direct.max() < 7e5
    assert np.max(np.abs(cos_v - np.cos(direct))) * 1e-3 <= 1e-18
    assert np.max(np.abs(sin_v - np.sin(direct))) * 1e-3 <= 1e-18
