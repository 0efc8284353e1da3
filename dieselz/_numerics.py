"""Divided differences of the exponential, exact to rounding for any arguments.

They give the zero-order-hold equivalent (sampling) and the continuous step of Gp(s)
(engine) without the cancellation of the textbook partial fractions when T1 ~ T2, and
without overflow when the two time constants are far apart.
"""

from __future__ import annotations

from math import factorial

import numpy as np

__all__ = ["exp_dd1", "exp_dd", "exp_dd2", "exp_phi2", "exp_dd3", "polymul"]


def exp_dd1(a):
    """E[0, a] = expm1(a)/a (1 at a = 0)."""
    a = np.asarray(a, dtype=float)
    small = a == 0.0
    safe = np.where(small, 1.0, a)
    return np.where(small, 1.0, np.expm1(safe) / safe)


def exp_dd(a, b):
    """E[a, b] = (e^a - e^b)/(a - b).

    |a - b| <= 2: e^{(a+b)/2} sinhc((a-b)/2), free of cancellation; farther apart the
    direct quotient, which then loses less than a bit (and cannot overflow in sinh).
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    h = 0.5 * (a - b)
    near = np.abs(h) <= 1.0
    hn = np.where(near, h, 1.0)
    tiny = np.abs(hn) < 1e-8
    hs = np.where(tiny, 1.0, hn)
    sinhc = np.where(tiny, 1.0 + hn * hn / 6.0, np.sinh(hs) / hs)
    close = np.exp(0.5 * (a + b)) * sinhc
    diff = np.where(near, 1.0, a - b)
    with np.errstate(over="ignore", invalid="ignore"):
        far = (np.exp(a) - np.exp(b)) / diff
    return np.where(near, close, far)


_SERIES_TERMS = 24
_INV_FACT = np.array([1.0 / factorial(k + 2) for k in range(_SERIES_TERMS)])


def exp_dd2(a, b):
    """Second divided difference E[0, a, b] of exp, for a <= b <= 0.

    |a| < 1: the series sum_k h_k(a, b)/(k+2)!, h_k the complete homogeneous polynomial
    (24 terms: below 1e-20 relative); otherwise (E[a, b] - E[0, b]) / a, which then loses
    at most a small factor.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    use_series = np.abs(a) < 1.0
    sa = np.where(use_series, a, 0.0)
    sb = np.where(use_series, b, 0.0)
    h = np.ones_like(sa)
    bk = np.ones_like(sb)
    total = _INV_FACT[0] * h
    for k in range(1, _SERIES_TERMS):
        bk = bk * sb
        h = sa * h + bk
        total = total + _INV_FACT[k] * h
    safe_a = np.where(use_series, -1.0, a)
    direct = (exp_dd(a, b) - exp_dd1(b)) / safe_a
    return np.where(use_series, total, direct)


def polymul(x, y):
    """Product of batched polynomials: the convolution of the last axes (either power order)."""
    out = np.zeros(np.broadcast_shapes(x.shape[:-1], y.shape[:-1]) + (x.shape[-1] + y.shape[-1] - 1,))
    for i in range(x.shape[-1]):
        out[..., i:i + y.shape[-1]] += x[..., i:i + 1] * y
    return out


_INV_FACT3 = np.array([1.0 / factorial(k + 3) for k in range(_SERIES_TERMS)])
_INV_FACT2 = np.array([1.0 / factorial(k + 2) for k in range(_SERIES_TERMS)])


def exp_phi2(a):
    """phi_2(a) = E[0, 0, a] = (e^a - 1 - a)/a^2 (1/2 at a = 0).

    |a| < 1: its series (24 terms, below 1e-20 relative); otherwise (E[0, a] - 1)/a, which
    then loses at most a small factor.
    """
    a = np.asarray(a, dtype=float)
    small = np.abs(a) < 1.0
    sa = np.where(small, a, 0.0)
    total = np.zeros_like(sa)
    for k in range(_SERIES_TERMS - 1, -1, -1):         # Horner: sum a^k/(k+2)!
        total = total * sa + _INV_FACT2[k]
    safe = np.where(small, 1.0, a)
    return np.where(small, total, (exp_dd1(safe) - 1.0) / safe)


def exp_dd3(a, b):
    """Third divided difference E[0, 0, a, b] of exp (= the divided difference of phi_2), any real a, b.

    Both |a|, |b| < 1: the series sum_k h_k(a, b)/(k+3)!, h_k the complete homogeneous
    polynomial; otherwise, with |a| >= |b| (the arguments are swapped where needed, as the
    divided difference is symmetric), (E[0, a, b] - E[0, 0, b]) / a.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    swap = np.abs(b) > np.abs(a)
    a, b = np.where(swap, b, a), np.where(swap, a, b)
    use_series = np.abs(a) < 1.0
    sa = np.where(use_series, a, 0.0)
    sb = np.where(use_series, b, 0.0)
    h = np.ones_like(sa)
    bk = np.ones_like(sb)
    total = _INV_FACT3[0] * h
    for k in range(1, _SERIES_TERMS):
        bk = bk * sb
        h = sa * h + bk
        total = total + _INV_FACT3[k] * h
    safe_a = np.where(use_series, -1.0, a)
    lo, hi = np.minimum(safe_a, b), np.maximum(safe_a, b)
    direct = (exp_dd2(lo, hi) - exp_phi2(b)) / safe_a
    return np.where(use_series, total, direct)
