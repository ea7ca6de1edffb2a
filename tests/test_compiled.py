"""The compiled primitives round as the interpreter does (accompany_gym/compiled.py)."""

from __future__ import annotations

import math
import sys
from fractions import Fraction

import numpy as np
import pytest
from numba import njit

from accompany_gym.compiled import blas_ddot, blas_like_haswell, fma, hypot

pytestmark = pytest.mark.skipif(
    sys.version_info < (3, 11), reason="the port follows CPython 3.11+ (3.10 is not checked)"
)


@njit(cache=True)
def _hypot_many(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = hypot(a[i], b[i])


@njit(cache=True)
def _fma_many(a: np.ndarray, b: np.ndarray, c: np.ndarray, out: np.ndarray) -> None:
    for i in range(a.size):
        out[i] = fma(a[i], b[i], c[i])


def _same_bits(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    return (x.view(np.int64) == y.view(np.int64)) | (np.isnan(x) & np.isnan(y))


def _pairs(name: str, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    sign = rng.choice([-1.0, 1.0], n)
    if name == "metres":  # the scenes' distances
        return rng.uniform(-20, 20, n), rng.uniform(-20, 20, n)
    if name == "every exponent":
        return sign * np.exp(rng.uniform(-700, 700, n)), np.exp(rng.uniform(-700, 700, n))
    if name == "nearly equal":
        a = rng.uniform(-1, 1, n)
        return a, sign * a * (1 + rng.uniform(-1e-8, 1e-8, n))
    if name == "very unequal":
        return rng.uniform(-1, 1, n), sign * rng.uniform(0, 1e-9, n)
    if name == "subnormal":  # below 2**-1024: the one branch that differs between versions
        return rng.uniform(-1, 1, n) * 1e-310, rng.uniform(-1, 1, n) * 1e-312
    bits = rng.integers(0, 2**64, (2, n), dtype=np.uint64, endpoint=False)
    return bits[0].view(np.float64), bits[1].view(np.float64)  # any float64, NaNs included


@pytest.mark.parametrize(
    "name", ["metres", "every exponent", "nearly equal", "very unequal", "subnormal", "any bits"]
)
def test_hypot_is_math_hypot_bit_for_bit(name: str) -> None:
    rng = np.random.default_rng(sum(map(ord, name)))
    a, b = _pairs(name, 200_000, rng)
    out = np.empty(len(a))
    _hypot_many(a, b, out)
    ref = np.array([math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())])
    bad = ~_same_bits(out, ref)
    assert not bad.any(), (
        f"{int(bad.sum())} of {len(a)} differ, e.g. hypot({a[bad][0]!r}, {b[bad][0]!r}) = "
        f"{out[bad][0]!r}, math.hypot gives {ref[bad][0]!r}"
    )


def test_the_c_library_hypot_is_not_math_hypot() -> None:
    """Why the port exists: numpy's (the C library's) hypot differs from CPython's on some
    pairs, so a kernel calling it would change the env's episodes."""
    rng = np.random.default_rng(0)
    a, b = _pairs("metres", 200_000, rng)
    ref = np.array([math.hypot(x, y) for x, y in zip(a.tolist(), b.tolist())])
    assert (~_same_bits(np.hypot(a, b), ref)).sum() > 100


@njit(cache=True)
def _hypot_one(x: float, y: float) -> float:
    return hypot(x, y)


def test_hypot_special_values() -> None:
    special = [0.0, -0.0, math.inf, -math.inf, math.nan, 5e-324, 2.2250738585072014e-308,
               1.7976931348623157e308, 1.0, -3.0, 1e-320, 4.0]
    for x in special:
        for y in special:
            got, ref = _hypot_one(x, y), math.hypot(x, y)
            if math.isnan(ref):
                assert math.isnan(got), (x, y, got)
            else:
                assert got == ref and math.copysign(1, got) == math.copysign(1, ref), (x, y)
    assert _hypot_one(3.0, 4.0) == 5.0
    assert hypot(0.1, 0.7) == math.hypot(0.1, 0.7)  # the interpreter's own


def test_fma_rounds_once() -> None:
    """Against the exact product and sum in rational arithmetic, rounded once."""
    rng = np.random.default_rng(3)
    n = 20_000
    a, b, c = rng.uniform(-1, 1, n), rng.uniform(-1, 1, n), rng.uniform(-1, 1, n)
    c[: n // 2] = -(a[: n // 2] * b[: n // 2])  # the error term of a product: where it matters
    out = np.empty(n)
    _fma_many(a, b, c, out)
    exact = np.array(
        [float(Fraction(x) * Fraction(y) + Fraction(z)) for x, y, z in zip(a, b, c)]
    )
    assert np.array_equal(out, exact)
    assert not np.array_equal(out, a * b + c)  # two roundings differ somewhere


@njit(cache=True)
def _ddot(x: np.ndarray, y: np.ndarray) -> float:
    return blas_ddot(x, y)


@pytest.mark.skipif(
    not blas_like_haswell(), reason="numpy's BLAS here is not OpenBLAS's Haswell kernels"
)
def test_blas_ddot_is_numpys_1d_product_here():
    """numpy's ``x @ y`` on this machine's OpenBLAS (its Haswell ddot kernel), bit for bit, for
    every length from 0 to 70 and a few longer, and rows of a matrix (what the MPC's safety
    rows need); a plain sequential sum differs once there is a block of 16."""
    rng = np.random.default_rng(9)
    seq_differs = 0
    for n in [*range(71), 100, 257]:
        for _ in range(200):
            x, y = rng.normal(size=n), rng.normal(size=n)
            assert _ddot(x, y) == x @ y, n
            seq_differs += n >= 16 and float(np.cumsum(x * y)[-1]) != x @ y
    big = rng.normal(size=(40, 20))
    assert _ddot(big[3], big[7]) == big[3] @ big[7]
    assert seq_differs > 1000


def test_py_clamp_is_min_of_max_interpreted_and_compiled():
    """py_clamp(x, lo, hi) is min(max(x, lo), hi) to the bit, in the interpreter and compiled
    into a kernel: signed zeros, infinities, NaN and values at the bounds."""
    import math

    from numba import njit

    from accompany_gym.compiled import py_clamp

    compiled = njit(lambda x, lo, hi: py_clamp(x, lo, hi))
    vals = [0.0, -0.0, 1.0, -1.0, 2.5, -2.5, math.inf, -math.inf, math.nan, 5e-324]
    for x in vals:
        for lo in vals:
            for hi in vals:
                want = np.float64(min(max(x, lo), hi)).tobytes()
                assert np.float64(py_clamp(x, lo, hi)).tobytes() == want, (x, lo, hi)
                assert np.float64(compiled(x, lo, hi)).tobytes() == want, (x, lo, hi)
