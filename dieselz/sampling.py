"""Sampling: the firing interval and the zero-order-hold discretisation (7)-(12).

G(z) = (1 - z^-1) Z{Gp(s)/s} = (b1 z + b2) / (z^2 + a1 z + a2)      (9), (12)

computed in closed form from divided differences of the exponential, so that it is exact
to rounding for any T, T1 and T2, including T1 = T2 and very fast or very slow sampling.
"""

from __future__ import annotations

from dataclasses import dataclass
import numpy as np

from ._numerics import exp_dd, exp_dd1, exp_dd2

__all__ = ["SampledPlant", "firing_interval_s", "zoh"]


@dataclass(frozen=True)
class SampledPlant:
    """G(z) in the paper's notation (12), batch-shaped.

    ``b`` is (batch, n) = [b1 .. bn]; ``a`` is (batch, n+1) = [1, a1 .. an]; ``poles`` are
    the discrete poles [exp(-T/T1), exp(-T/T2)] (fast first), ``period_s`` the sampling period.
    """

    period_s: np.ndarray
    b: np.ndarray
    a: np.ndarray
    poles: np.ndarray

    @property
    def zeros(self) -> np.ndarray:
        """Zero of G(z), (batch, 1): -b2/b1."""
        return (-self.b[..., 1] / self.b[..., 0])[..., None]

    @property
    def dc_gain(self) -> np.ndarray:
        """G(1) = sum(b)/sum(a), the steady-state gain A0 of (10)."""
        return self.b.sum(axis=-1) / self.a.sum(axis=-1)


def firing_interval_s(cylinders, stroke, omega_rad_s):
    """The firing interval T = 2 pi/(N omega) (2-stroke) or 4 pi/(N omega) (4-stroke), s."""
    return np.pi * np.asarray(stroke, float) / (np.asarray(cylinders, float) * np.asarray(omega_rad_s, float))


def zoh(gain, t1_s, t2_s, period_s) -> SampledPlant:
    """Zero-order-hold equivalent of Ks/((1 + s T1)(1 + s T2)) at period T (9)-(12).

    In the cascade realisation x2' = -x2/T2 + u, x1' = -x1/T1 + x2, y = Ks x1/(T1 T2):
    Phi = [[e1, T E[-x1,-x2]], [0, e2]], Gamma = [T^2 E[0,-x1,-x2], T E[0,-x2]] with
    x_i = T/T_i, e_i = exp(-x_i); then b1 = c Gamma and b2 = c (Phi - tr(Phi) I) Gamma,
    a1 = -(e1 + e2), a2 = e1 e2. Symmetric in T1, T2; the faster pole is used where that
    avoids cancellation.
    """
    gain, t1, t2, T = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (gain, t1_s, t2_s, period_s)))
    x_fast = T / np.minimum(t1, t2)
    x_slow = T / np.maximum(t1, t2)
    a_, b_ = -x_fast, -x_slow              # a <= b <= 0
    e_ab = exp_dd(a_, b_)
    e_0ab = exp_dd2(a_, b_)
    scale = gain * x_fast * x_slow
    b1 = scale * e_0ab
    b2 = scale * (e_ab * exp_dd1(a_) - np.exp(a_) * e_0ab)
    p_fast, p_slow = np.exp(a_), np.exp(b_)
    one = np.ones_like(T)
    return SampledPlant(
        period_s=T,
        b=np.stack([b1, b2], axis=-1),
        a=np.stack([one, -(p_fast + p_slow), p_fast * p_slow], axis=-1),
        poles=np.stack([p_fast, p_slow], axis=-1),
    )
