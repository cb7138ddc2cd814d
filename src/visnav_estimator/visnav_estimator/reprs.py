"""Python's ``repr`` of many float64 values at once, compiled (the diagnostics' numbers).

The estimator's ``/diagnostics`` carry about sixteen floats an epoch as text, written as
``repr(float)`` (the shortest decimal string that reads back to the same double), and
CPython's ``repr`` costs about 0.5 µs a float, the largest single cost of rendering an
epoch. :func:`float_reprs` produces the same strings with Ryu (Ulf Adams, "Ryū: fast
float-to-string conversion", PLDI 2018), compiled with :func:`visnav_estimator._jit.kernel`.

Ryu, for a finite non-zero double ``v = m2 · 2^e2`` (``e2`` already lowered by 2 so the
interval bounds are integers): the candidates are ``u = 4·m2 − 1 − mm_shift``,
``w = 4·m2``, ``x = 4·m2 + 2`` (the halfway points to the neighbouring doubles and the
value, times 4). Multiplying each by ``2^e2`` and dividing by ``10^e10`` with the
125-bit tables of ``5^i`` and ``2^k / 5^i`` (built here exactly with Python integers)
gives integers ``vm < vr < vp`` that bound the decimal representations; removing digits
while ``vp / 10 > vm / 10`` (with the trailing-zero tracking that makes the boundary
cases exact, and round-half-even on the last removed digit) leaves the shortest digit
string inside the rounding interval that is closest to ``v``, which is what CPython's
``repr`` (David Gay's ``dtoa`` mode 0) returns. The 64 × 64 → 128-bit products are done
in four 32-bit halves.

The text then follows CPython's ``float_repr_style = 'short'`` layout: with ``decpt``
the position of the decimal point after the first digit count, exponent notation when
``decpt <= -4`` or ``decpt > 16`` (``1e-05``, ``1.5e+300``: at least two exponent
digits), else positional with at least one digit after the point (``100.0``,
``0.001``); ``0.0``, ``-0.0``, ``inf``, ``-inf``, ``nan``.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from visnav_estimator._jit import kernel

__all__ = ["MAX_REPR_LENGTH", "float_reprs", "warm_up"]

#: Longest text of a float64 repr (``-2.2250738585072014e-308``).
MAX_REPR_LENGTH = 24

_POW5_INV_BITCOUNT = 125
_POW5_BITCOUNT = 125
_MASK64 = (1 << 64) - 1


def _tables() -> tuple[npt.NDArray[np.uint64], npt.NDArray[np.uint64]]:
    """Ryu's ``DOUBLE_POW5_INV_SPLIT`` (342 rows) and ``DOUBLE_POW5_SPLIT`` (326 rows).

    Row ``i`` is ``(low 64 bits, high 64 bits)`` of ``⌊2^(bits(5^i) − 1 + 125) / 5^i⌋ + 1``
    and of ``5^i`` scaled to exactly 125 bits.
    """
    inv = np.zeros((342, 2), dtype=np.uint64)
    for i in range(342):
        pow5 = 5**i
        value = (1 << (pow5.bit_length() - 1 + _POW5_INV_BITCOUNT)) // pow5 + 1
        inv[i] = (value & _MASK64, value >> 64)
    pos = np.zeros((326, 2), dtype=np.uint64)
    for i in range(326):
        pow5 = 5**i
        shift = pow5.bit_length() - _POW5_BITCOUNT
        value = pow5 >> shift if shift >= 0 else pow5 << -shift
        pos[i] = (value & _MASK64, value >> 64)
    return inv, pos


_POW5_INV_SPLIT, _POW5_SPLIT = _tables()
_U0 = np.uint64(0)
_U1 = np.uint64(1)
_U2 = np.uint64(2)
_U4 = np.uint64(4)
_U5 = np.uint64(5)
_U10 = np.uint64(10)
_U32 = np.uint64(32)
_U52 = np.uint64(52)
_U63 = np.uint64(63)
_U64 = np.uint64(64)
_U100 = np.uint64(100)
_MASK32 = np.uint64(0xFFFFFFFF)
_MANTISSA_MASK = np.uint64((1 << 52) - 1)
_EXPONENT_MASK = np.uint64(0x7FF)
_IMPLICIT_BIT = np.uint64(1 << 52)


@kernel
def _mul_shift64(m: np.uint64, mul_lo: np.uint64, mul_hi: np.uint64, j: int) -> np.uint64:
    """``⌊m · (mul_hi · 2⁶⁴ + mul_lo) / 2^j⌋`` for ``64 < j < 128`` (low 64 bits)."""
    m_lo = m & _MASK32
    m_hi = m >> _U32
    # m * mul_lo, 128 bits: only the high word is needed
    a_lo = mul_lo & _MASK32
    a_hi = mul_lo >> _U32
    b00 = m_lo * a_lo
    b01 = m_lo * a_hi
    b10 = m_hi * a_lo
    b11 = m_hi * a_hi
    mid1 = b10 + (b00 >> _U32)
    mid2 = b01 + (mid1 & _MASK32)
    hi0 = b11 + (mid1 >> _U32) + (mid2 >> _U32)
    # m * mul_hi, 128 bits
    c_lo = mul_hi & _MASK32
    c_hi = mul_hi >> _U32
    d00 = m_lo * c_lo
    d01 = m_lo * c_hi
    d10 = m_hi * c_lo
    d11 = m_hi * c_hi
    nid1 = d10 + (d00 >> _U32)
    nid2 = d01 + (nid1 & _MASK32)
    hi2 = d11 + (nid1 >> _U32) + (nid2 >> _U32)
    lo2 = (nid2 << _U32) | (d00 & _MASK32)
    # (m * mul) >> 64 = hi0 + (hi2, lo2), then >> (j - 64)
    s_lo = lo2 + hi0
    s_hi = hi2
    if s_lo < lo2:
        s_hi += _U1
    dist = np.uint64(j - 64)
    return (s_hi << (_U64 - dist)) | (s_lo >> dist)


@kernel
def _pow5_factor(value: np.uint64) -> int:
    count = 0
    while value > _U0 and value % _U5 == _U0:
        value //= _U5
        count += 1
    return count


@kernel
def _pow5bits(e: int) -> int:
    return ((e * 1217359) >> 19) + 1


@kernel
def _shortest(bits: np.uint64) -> tuple[np.uint64, int]:
    """Ryu's ``d2d``: ``(digits, exponent)`` with ``v = digits · 10^exponent``, shortest."""
    ieee_mantissa = bits & _MANTISSA_MASK
    ieee_exponent = int((bits >> _U52) & _EXPONENT_MASK)
    if ieee_exponent == 0:
        e2 = 1 - 1023 - 52 - 2
        m2 = ieee_mantissa
    else:
        e2 = ieee_exponent - 1023 - 52 - 2
        m2 = _IMPLICIT_BIT | ieee_mantissa
    accept_bounds = (m2 & _U1) == _U0
    mv = _U4 * m2
    mm_shift = _U1 if (ieee_mantissa != _U0 or ieee_exponent <= 1) else _U0
    vm_trailing_zeros = False
    vr_trailing_zeros = False
    if e2 >= 0:
        q = ((e2 * 78913) >> 18) - (1 if e2 > 3 else 0)
        e10 = q
        k = _POW5_INV_BITCOUNT + _pow5bits(q) - 1
        i = -e2 + q + k
        lo, hi = _POW5_INV_SPLIT[q, 0], _POW5_INV_SPLIT[q, 1]
        vr = _mul_shift64(mv, lo, hi, i)
        vp = _mul_shift64(mv + _U2, lo, hi, i)
        vm = _mul_shift64(mv - _U1 - mm_shift, lo, hi, i)
        if q <= 21:
            if mv % _U5 == _U0:
                vr_trailing_zeros = _pow5_factor(mv) >= q
            elif accept_bounds:
                vm_trailing_zeros = _pow5_factor(mv - _U1 - mm_shift) >= q
            elif _pow5_factor(mv + _U2) >= q:
                vp -= _U1
    else:
        q = ((-e2 * 732923) >> 20) - (1 if -e2 > 1 else 0)
        e10 = q + e2
        i = -e2 - q
        k = _pow5bits(i) - _POW5_BITCOUNT
        j = q - k
        lo, hi = _POW5_SPLIT[i, 0], _POW5_SPLIT[i, 1]
        vr = _mul_shift64(mv, lo, hi, j)
        vp = _mul_shift64(mv + _U2, lo, hi, j)
        vm = _mul_shift64(mv - _U1 - mm_shift, lo, hi, j)
        if q <= 1:
            vr_trailing_zeros = True
            if accept_bounds:
                vm_trailing_zeros = mm_shift == _U1
            else:
                vp -= _U1
        elif q < 63:
            vr_trailing_zeros = (mv & ((_U1 << np.uint64(q)) - _U1)) == _U0
    removed = 0
    last_removed = _U0
    if vm_trailing_zeros or vr_trailing_zeros:
        while vp // _U10 > vm // _U10:
            vm_trailing_zeros = vm_trailing_zeros and vm % _U10 == _U0
            vr_trailing_zeros = vr_trailing_zeros and last_removed == _U0
            last_removed = vr % _U10
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        if vm_trailing_zeros:
            while vm % _U10 == _U0:
                vr_trailing_zeros = vr_trailing_zeros and last_removed == _U0
                last_removed = vr % _U10
                vr //= _U10
                vp //= _U10
                vm //= _U10
                removed += 1
        if vr_trailing_zeros and last_removed == _U5 and vr % _U2 == _U0:
            last_removed = _U4  # an exact tie: round to even
        up = (vr == vm and (not accept_bounds or not vm_trailing_zeros)) or last_removed >= _U5
        output = vr + (_U1 if up else _U0)
    else:
        round_up = False
        if vp // _U100 > vm // _U100:
            round_up = bool(vr % _U100 >= np.uint64(50))
            vr //= _U100
            vp //= _U100
            vm //= _U100
            removed += 2
        while vp // _U10 > vm // _U10:
            round_up = bool(vr % _U10 >= _U5)
            vr //= _U10
            vp //= _U10
            vm //= _U10
            removed += 1
        output = vr + (_U1 if (vr == vm or round_up) else _U0)
    return output, e10 + removed


@kernel
def _write_repr(
    value: float, bits: np.uint64, out: npt.NDArray[np.uint8], at: int,
    scratch: npt.NDArray[np.uint8],
) -> int:
    """Write ``repr(value)`` (``bits`` its IEEE bits) as ASCII at ``out[at:]``; returns the end."""
    if value != value:
        out[at] = 110  # n
        out[at + 1] = 97  # a
        out[at + 2] = 110  # n
        return at + 3
    if bits >> _U63:
        out[at] = 45  # -
        at += 1
        value = -value
    if value == np.inf:
        out[at] = 105  # i
        out[at + 1] = 110  # n
        out[at + 2] = 102  # f
        return at + 3
    if value == 0.0:
        out[at] = 48
        out[at + 1] = 46
        out[at + 2] = 48
        return at + 3
    digits, exponent = _shortest(bits & ~(_U1 << _U63))
    n = 0
    while digits > _U0:
        scratch[n] = np.uint8(48 + np.int64(digits % _U10))
        digits //= _U10
        n += 1
    decpt = n + exponent
    use_exp = decpt <= -4 or decpt > 16
    exp10 = decpt - 1
    if use_exp:
        decpt = 1
    if decpt <= 0:
        out[at] = 48
        out[at + 1] = 46
        at += 2
        for _ in range(-decpt):
            out[at] = 48
            at += 1
        for d in range(n - 1, -1, -1):
            out[at] = scratch[d]
            at += 1
    elif decpt >= n:
        for d in range(n - 1, -1, -1):
            out[at] = scratch[d]
            at += 1
        for _ in range(decpt - n):
            out[at] = 48
            at += 1
        if not use_exp:
            out[at] = 46
            out[at + 1] = 48
            at += 2
    else:
        for d in range(n):
            out[at] = scratch[n - 1 - d]
            at += 1
            if d == decpt - 1:
                out[at] = 46
                at += 1
    if use_exp:
        out[at] = 101  # e
        out[at + 1] = 45 if exp10 < 0 else 43  # - or +
        at += 2
        e = -exp10 if exp10 < 0 else exp10
        if e >= 100:
            out[at] = 48 + e // 100
            at += 1
        out[at] = 48 + (e // 10) % 10
        out[at + 1] = 48 + e % 10
        at += 2
    return at


@kernel
def _reprs(
    values: npt.NDArray[np.float64], bits: npt.NDArray[np.uint64], out: npt.NDArray[np.uint8]
) -> int:
    """The reprs of ``values`` into ``out``, separated by newlines; returns the length."""
    scratch = np.empty(20, dtype=np.uint8)
    at = 0
    for i in range(values.shape[0]):
        if i:
            out[at] = 10  # newline
            at += 1
        at = _write_repr(values[i], bits[i], out, at, scratch)
    return at


def float_reprs(values: npt.ArrayLike) -> list[str]:
    """``[repr(float(v)) for v in values]``, the text compiled.

    Args:
        values: float64 values, any shape (read in C order); NaN and inf allowed.

    Returns:
        One string per value, equal to Python's ``repr`` of the value as a float.
    """
    flat = np.ascontiguousarray(values, dtype=np.float64).reshape(-1)
    if not flat.shape[0]:
        return []
    out = np.empty(flat.shape[0] * (MAX_REPR_LENGTH + 1), dtype=np.uint8)
    end = _reprs(flat, flat.view(np.uint64), out)
    return out[:end].tobytes().decode("ascii").split("\n")


def warm_up() -> None:
    """Compile (or load from the cache) the kernels with a call on a few values."""
    float_reprs(np.array([0.0, -1.5, 1e-7, 1e300, 5e-324, np.inf, np.nan, 123.456]))
