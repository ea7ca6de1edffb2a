"""Floating-point primitives for compiled (numba) code that round as the interpreter does.

Compiled hot loops must give the same numbers as the Python and numpy code they replace, bit
for bit (the env's episodes must not change when a loop is compiled). Two operations do not
come out the same by default:

* :func:`hypot`: CPython's ``math.hypot`` is not the C library's ``hypot`` (which is what
  numba's ``math.hypot`` calls): it scales the coordinates by a power of two, squares them
  exactly (a double-length product), sums with error terms and applies one Newton correction
  to the square root, which makes it correctly rounded in practice; the two differ in about
  one pair in 200. This is the same computation, written for numba, as CPython 3.11 has it
  (3.12 changed only the branch for pairs below 2**-1024, followed here by version; 3.10 is
  not checked, having no 3.10 here): tests/test_compiled.py checks it against ``math.hypot``
  on 1.2 million pairs and the edge cases (zeros, subnormals, infinities, NaN).
* :func:`fma`: ``a * b + c`` rounded once, as the BLAS kernel behind numpy's ``@`` computes a
  dot product of two on this machine (the LiDAR's caster needs it to match numpy's).

Everything else compiled code uses (``+ - * /``, ``sqrt``, ``%``, ``math.sin`` and friends
through the same C library) rounds as the interpreter does; numba does not contract or
reorder floating-point operations unless asked (``fastmath``), and no kernel here asks. Two
traps remain, for whoever writes a kernel: ``x ** 4`` with an integer exponent is repeated
multiplication in numba and the C library's ``pow`` in CPython (write ``math.pow(x, 4.0)``
where it must match), and the builtin ``min``/``max`` keep their first argument on a tie,
which decides the sign of a zero (:func:`py_min`, :func:`py_max`).
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable

import numpy as np
from numba import njit
from numba.core import types
from numba.extending import intrinsic, overload, register_jitable

#: The smallest positive normal float64.
_DBL_MIN = 2.2250738585072014e-308
#: How ``math.hypot`` treats a pair below 2**-1024 (the one branch that changed in 3.12).
_SUBNORMALS_SCALED = sys.version_info >= (3, 12)


@intrinsic
def _fma_intrinsic(typingctx, a, b, c):
    """``a * b + c`` rounded once (LLVM's fma)."""
    sig = types.float64(types.float64, types.float64, types.float64)

    def codegen(context, builder, signature, args):
        return builder.fma(*args)

    return sig, codegen


#: :func:`_fma_intrinsic` as compiled code calls it (mypy sees the intrinsic's typing hook).
fma: Callable[[float, float, float], float] = _fma_intrinsic  # type: ignore[assignment]


@njit(cache=True, inline="always")
def _norm_scaled(a: float, b: float, big: float) -> float:
    """sqrt(a^2 + b^2) for finite ``0 <= a, b <= big``, ``0 < big`` with ``2**-e`` finite
    (``e`` its binary exponent), as CPython's ``vector_norm`` computes it."""
    _, e = math.frexp(big)
    scale = math.ldexp(1.0, -e)  # big * scale in [0.5, 1): the scaling loses nothing
    csum = 1.0
    frac1 = 0.0
    frac2 = 0.0
    for x in (a * scale, b * scale):
        hi = x * x  # x^2 = hi + lo exactly
        lo = fma(x, x, -hi)
        s = csum + hi  # csum + hi = s + err exactly (|csum| >= |hi|)
        err = (csum - s) + hi
        csum = s
        frac1 += lo
        frac2 += err
    h = math.sqrt(csum - 1.0 + (frac1 + frac2))
    hi = -h * h  # one Newton step on the rounding error of the square root
    lo = fma(-h, h, -hi)
    s = csum + hi
    err = (csum - s) + hi
    csum = s
    frac1 += lo
    frac2 += err
    x = csum - 1.0 + (frac1 + frac2)
    h += x / (2.0 * h)
    return h / scale


@njit(cache=True)
def _hypot_exact(x: float, y: float) -> float:
    """``math.hypot(x, y)`` as CPython 3.11+ computes it, for compiled code (bit for bit)."""
    a = abs(x)
    b = abs(y)
    big = a if a > b else b
    if math.isinf(a) or math.isinf(b):
        return math.inf
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if big == 0.0:
        return big
    _, e = math.frexp(big)
    if e < -1023:  # 2**-e would overflow
        if _SUBNORMALS_SCALED:  # CPython 3.12+: scale them into the normal range
            return _DBL_MIN * _norm_scaled(a / _DBL_MIN, b / _DBL_MIN, big / _DBL_MIN)
        # CPython 3.11: divide by the larger instead, with a plainer sum
        csum = 1.0
        frac = 0.0
        for x in (a / big, b / big):
            x = x * x
            old = csum
            csum += x
            frac += (old - csum) + x
        return big * math.sqrt(csum - 1.0 + frac)
    return _norm_scaled(a, b, big)


def hypot(x: float, y: float) -> float:
    """``math.hypot(x, y)``: in the interpreter CPython's own, in compiled code (a kernel, or a
    :func:`numba.extending.register_jitable` function compiled into one) the port above. Code
    written once with this runs the same both ways."""
    return math.hypot(x, y)


@overload(hypot)
def _hypot_compiled(x, y):
    return lambda x, y: _hypot_exact(x, y)


@register_jitable
def py_min(a: float, b: float) -> float:
    """The builtin ``min(a, b)`` (``b`` only when ``b < a``), signed zeros included."""
    return b if b < a else a


@register_jitable
def py_max(a: float, b: float) -> float:
    """The builtin ``max(a, b)`` (``b`` only when ``b > a``), signed zeros included."""
    return b if b > a else a


@register_jitable
def py_clamp(x: float, lo: float, hi: float) -> float:
    """``min(max(x, lo), hi)`` with the builtins' ties and NaN (``lo`` only when ``lo > x``,
    then ``hi`` only when ``hi <`` that), in one call instead of two."""
    x = lo if lo > x else x
    return hi if hi < x else x


@njit(cache=True)
def blas_ddot(x: np.ndarray, y: np.ndarray) -> float:
    """numpy's ``x @ y`` for 1-D float64 arrays as this machine's OpenBLAS computes it (its
    Haswell ``ddot`` kernel, which numpy calls): blocks of 16 accumulated with ``fma`` in 16
    lanes (4 vectors of 4), each vector's high half added onto its low half, the vectors summed
    in pairs, the two lanes added, then the remainder summed plainly in order. Another OpenBLAS
    kernel (an AVX-512 CPU) rounds its own way; tests/test_compiled.py checks this one."""
    n = x.shape[0]
    n1 = n - n % 16
    s = 0.0
    if n1:
        # The 16 lanes as scalars (lane l of vector i is a{4 i + l}): no allocation a call.
        a0 = a1 = a2 = a3 = a4 = a5 = a6 = a7 = 0.0
        a8 = a9 = a10 = a11 = a12 = a13 = a14 = a15 = 0.0
        for b in range(0, n1, 16):
            a0 = fma(x[b + 0], y[b + 0], a0)
            a1 = fma(x[b + 1], y[b + 1], a1)
            a2 = fma(x[b + 2], y[b + 2], a2)
            a3 = fma(x[b + 3], y[b + 3], a3)
            a4 = fma(x[b + 4], y[b + 4], a4)
            a5 = fma(x[b + 5], y[b + 5], a5)
            a6 = fma(x[b + 6], y[b + 6], a6)
            a7 = fma(x[b + 7], y[b + 7], a7)
            a8 = fma(x[b + 8], y[b + 8], a8)
            a9 = fma(x[b + 9], y[b + 9], a9)
            a10 = fma(x[b + 10], y[b + 10], a10)
            a11 = fma(x[b + 11], y[b + 11], a11)
            a12 = fma(x[b + 12], y[b + 12], a12)
            a13 = fma(x[b + 13], y[b + 13], a13)
            a14 = fma(x[b + 14], y[b + 14], a14)
            a15 = fma(x[b + 15], y[b + 15], a15)
        f0 = (a0 + a2) + (a4 + a6)
        f1 = (a8 + a10) + (a12 + a14)
        g0 = (a1 + a3) + (a5 + a7)
        g1 = (a9 + a11) + (a13 + a15)
        s = (f0 + f1) + (g0 + g1)
    for k in range(n1, n):
        s += y[k] * x[k]
    return s


def blas_like_haswell() -> bool:
    """Whether numpy's products round as :func:`blas_ddot` (and the ``fma`` chains of the
    compiled MPC rows) reproduce them: numpy on OpenBLAS, on an x86-64 CPU with AVX2 and FMA
    but not AVX-512 (OpenBLAS then runs its Haswell kernels). Elsewhere the compiled code is
    as deterministic, but numpy rounds its products its own way."""
    import platform

    if platform.machine().lower() not in ("x86_64", "amd64"):
        return False
    try:
        blas = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        with open("/proc/cpuinfo") as fh:
            flags = set(fh.read().split())
    except (OSError, KeyError, TypeError):
        return False
    return "openblas" in str(blas.get("name", "")) and {"avx2", "fma"} <= flags and "avx512f" not in flags
