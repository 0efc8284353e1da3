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


def _homogeneous_series(sa, sb, inv_fact):
    """sum_k h_k(sa, sb) inv_fact[k], h_k the complete homogeneous polynomial of degree k in
    (sa, sb): the series of a divided difference of exp with zeros (``inv_fact``: 1/(k+p+1)!)."""
    h = np.ones_like(sa)
    bk = np.ones_like(sb)
    total = inv_fact[0] * h
    for k in range(1, _SERIES_TERMS):
        bk = bk * sb
        h = sa * h + bk
        total = total + inv_fact[k] * h
    return total


def exp_dd2(a, b):
    """Second divided difference E[0, a, b] of exp, for a <= b <= 0.

    |a| < 1: the series sum_k h_k(a, b)/(k+2)!, h_k the complete homogeneous polynomial
    (24 terms: below 1e-20 relative); otherwise (E[a, b] - E[0, b]) / a, which then loses
    at most a small factor.
    """
    a, b = np.broadcast_arrays(np.asarray(a, dtype=float), np.asarray(b, dtype=float))
    use_series = np.abs(a) < 1.0
    total = _homogeneous_series(np.where(use_series, a, 0.0), np.where(use_series, b, 0.0), _INV_FACT)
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
    total = _homogeneous_series(np.where(use_series, a, 0.0), np.where(use_series, b, 0.0), _INV_FACT3)
    safe_a = np.where(use_series, -1.0, a)
    lo, hi = np.minimum(safe_a, b), np.maximum(safe_a, b)
    direct = (exp_dd2(lo, hi) - exp_phi2(b)) / safe_a
    return np.where(use_series, total, direct)


def _quadratic(b, c):
    """Roots of z^2 + b z + c (complex arrays), the larger one without cancellation."""
    disc = np.sqrt(0.25 * b * b - c)
    sign = np.where((np.conj(disc) * (-0.5 * b)).real >= 0, 1.0, -1.0)
    big = -0.5 * b + sign * disc
    with np.errstate(invalid="ignore", divide="ignore"):
        small = np.where(big != 0, c / big, 0.0)
    return big, small


def _cubic(b, c, d):
    """Roots of z^3 + b z^2 + c z + d (complex arrays): Cardano on the depressed cubic."""
    p = c - b * b / 3.0
    q = 2.0 * b ** 3 / 27.0 - b * c / 3.0 + d
    disc = np.sqrt(0.25 * q * q + p ** 3 / 27.0)
    s = -0.5 * q
    u3 = np.where(np.abs(s + disc) >= np.abs(s - disc), s + disc, s - disc)
    u = u3 ** (1.0 / 3.0)
    omega = np.exp(2j * np.pi / 3.0)
    roots = []
    with np.errstate(invalid="ignore", divide="ignore"):
        for k in range(3):
            uk = u * omega ** k
            t = np.where(uk != 0, uk - p / (3.0 * uk), 0.0)
            roots.append(t - b / 3.0)
    return roots


def _quartic(b, c, d, e):
    """Roots of z^4 + b z^3 + c z^2 + d z + e (complex arrays): Ferrari's resolvent cubic."""
    p = c - 3.0 * b * b / 8.0
    q = d - b * c / 2.0 + b ** 3 / 8.0
    r = e - b * d / 4.0 + b * b * c / 16.0 - 3.0 * b ** 4 / 256.0
    ms = _cubic(p, 0.25 * p * p - r, -0.125 * q * q)
    m = ms[0]
    for other in ms[1:]:
        m = np.where(np.abs(other) > np.abs(m), other, m)
    s = np.sqrt(2.0 * m)
    with np.errstate(invalid="ignore", divide="ignore"):
        shift = np.where(m != 0, s * q / (4.0 * m), 0.0)
    y1, y2 = _quadratic(-s, 0.5 * p + m + shift)
    y3, y4 = _quadratic(s, 0.5 * p + m - shift)
    return [y - b / 4.0 for y in (y1, y2, y3, y4)]


def poly_roots_small(desc):
    """Roots of batched real polynomials with a nonzero leading coefficient, descending
    (..., m+1): (..., m) complex.

    Degrees 1 to 4 in closed form (quadratic formula, Cardano, Ferrari), each root polished
    by two Newton steps and then checked: every root's backward error below 1e-12 and
    Vieta's sum and product of the roots within 1e-9 of the coefficients'. The points that
    fail the check, and every degree above 4, take the companion matrix's eigenvalues
    (LAPACK), so the answer is as good as that path's at a fraction of its cost (a batched
    small eigenvalue call costs about a microsecond a matrix).
    """
    desc = np.asarray(desc, dtype=float)
    m = desc.shape[-1] - 1
    batch = desc.shape[:-1]
    if m == 0:
        return np.zeros(batch + (0,), complex)
    lead = desc[..., :1]
    c = (desc[..., 1:] / lead).astype(complex)
    with np.errstate(all="ignore"):
        if m == 1:
            return -c
        if m > 4:
            return _companion_roots(desc)
        cols = [c[..., k] for k in range(m)]
        roots = np.stack({2: _quadratic, 3: _cubic, 4: _quartic}[m](*cols), axis=-1)
        monic = np.concatenate([np.ones(batch + (1,)), c.real], axis=-1)
        deriv = monic[..., :-1] * np.arange(m, 0, -1)
        for _ in range(2):
            f = _horner(monic, roots)
            df = _horner(deriv, roots)
            step = np.where(df != 0, f / df, 0.0)
            roots = np.where(np.isfinite(step), roots - step, roots)
        size = _horner(np.abs(monic), np.abs(roots))
        backward = np.abs(_horner(monic, roots)) / np.where(size > 0, size, 1.0)
        total, prod = roots.sum(axis=-1), roots.prod(axis=-1)
        c_sum, c_prod = -c[..., 0].real, (-1.0) ** m * c[..., -1].real
        scale_sum = np.abs(roots).sum(axis=-1)
        scale_prod = np.abs(roots).prod(axis=-1)
        good = (np.all(np.isfinite(roots), axis=-1) & np.all(backward <= 1e-12, axis=-1)
                & (np.abs(total - c_sum) <= 1e-9 * np.maximum(scale_sum, 1e-300))
                & (np.abs(prod - c_prod) <= 1e-9 * np.maximum(scale_prod, 1e-300)))
    if not np.all(good):
        bad = ~good
        roots[bad] = _companion_roots(desc[bad])
    return roots


def _horner(coeffs, z):
    acc = np.zeros(np.broadcast_shapes(coeffs.shape[:-1] + (1,), z.shape), dtype=np.result_type(coeffs, z))
    for i in range(coeffs.shape[-1]):
        acc = acc * z + coeffs[..., i, None]
    return acc


def _companion_roots(desc):
    """Roots by the eigenvalues of the companion matrix (LAPACK), NaN where not finite."""
    desc = np.asarray(desc, dtype=float)
    m = desc.shape[-1] - 1
    comp = np.zeros(desc.shape[:-1] + (m, m))
    with np.errstate(all="ignore"):
        comp[..., 0, :] = -desc[..., 1:] / desc[..., :1]
    if m > 1:
        idx = np.arange(m - 1)
        comp[..., idx + 1, idx] = 1.0
    finite = np.all(np.isfinite(comp), axis=(-2, -1))
    roots = np.linalg.eigvals(np.where(finite[..., None, None], comp, 0.0)).astype(complex)
    return np.where(finite[..., None], roots, np.nan)
