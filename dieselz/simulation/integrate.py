"""The nonlinear engine (1)-(5) with its air path between two firings: a fixed-step integrator.

The rack is held between firings, so the right-hand side is smooth inside each piece (the
combustion efficiency's knee at lambda_knee is its one kink). The classical fourth-order
Runge-Kutta method (Hairer, Norsett and Wanner, "Solving Ordinary Differential Equations I",
2nd ed., 1993, sec. II.1, the "classical" method) advances it in crank angle (dt/dtheta =
1/omega), in equal steps, ``STEPS_PER_FIRING`` of them a firing interval. The time events (a
load step, the end of the run) and a stall end a step where they fall: its length is found by
Newton's method on t(theta) for a time event, by bisection on the speed for a stall; a state
that is not finite ends the piece as DIVERGED.

Its error is 2e-9 of the speed (``STEPS_PER_FIRING`` says how it is measured), and against
scipy's DOP853 at rtol 1e-12 it is within 1e-9 of the speed at each firing through a load step
with the smoke limiter holding (tests/test_airpath.py).

``piece`` runs one engine of a batch (``simulation.firing`` loops over the engines and their
firings); numba compiles it, because a step is a few dozen floating-point operations and the
same loop in numpy would spend its time in the call overhead of small arrays.

The state of an engine, the same columns with or without a limiter, an air path or an
actuator (the column names T, OMEGA, ... below): t, omega, P_e, the shaft, load and fuel integrals, the [limiter]'s
boost, the turbocharger's rotor speed s and its turbine and compressor energy integrals, and
the [actuator]'s position x.

The actuator, dx/dt = clip((u - x)/tau, -R, R) with the command u held over a piece, moves
independently of the engine (the fuel path takes the pump's held sample of x, not x), so each
step advances it by its exact solution over the step's time (``_actuator_flow``) rather than
by the Runge-Kutta stages: a rate limit alone has a discontinuous right-hand side, on which
RK4 would chatter about the command, and the switch from the rate limit to the lag a kink.
"""

from __future__ import annotations

import math

import numpy as np

from ..airpath import (
    AIR_ROTOR_INERTIA,
    AIR_WIDTH,
    burned_fuel_kg_s,
    compressor_power_w,
    compressor_pressure_ratio,
    turbine_power_w,
)
from ._jit import jit

__all__ = [
    "STEPS_PER_FIRING",
    "STATE_WIDTH",
    "ACTUATOR",
    "PARAMETER_WIDTH",
    "REACHED",
    "TIME_EVENT",
    "STALLED",
    "DIVERGED",
    "piece",
    "engine_derivatives",
]

# RK4 steps a firing interval: 16, one an output point (``simulation.run.POINTS_PER_FIRING``),
# puts the step at 1/47 to 1/10 of the combustion lag alpha_v (the fastest dynamics) on the
# shipped engines. The stated error is 2e-9 of the speed: the change from doubling the steps,
# times 16/15 (Richardson; the error falls as h^4), stays below it on every shipped engine in a
# 10 % set-point step (tests/test_simulate.py; at most 1.4e-9, the paper's 5RTA58), and the speed
# at each firing is within 1e-9 of a DOP853 solution at rtol 1e-12 through a load step with the
# smoke limiter holding (tests/test_airpath.py; 3.6e-10). 32 steps were 16 times as accurate and
# made a robust sample 1.4 times as costly (farm-bench, 200 samples of W6L20).
STEPS_PER_FIRING = 16

# Columns of the state.
T, OMEGA, POWER, E_SHAFT, E_LOAD, M_FUEL, BOOST, ROTOR, E_TURBINE, E_COMPRESSOR, ACTUATOR = range(11)
STATE_WIDTH = 11

# Columns of an engine's constants (``engine_parameters``): the engine's, then the air path's
# (``airpath.AirPath.parameters``, from AIR_OFFSET on).
(
    P_PUMP,
    P_POWER_PER_FUEL,
    P_LAG,
    P_INERTIA,
    P_ETA_TR,
    P_LOAD_EXPONENT,
    P_FRICTION,
    P_BOOST_TAU,
    P_FULL_POWER,
    P_HAS_AIR,
    P_ACTUATOR_TAU,
    P_ACTUATOR_RATE,
) = range(12)
AIR_OFFSET = 12
PARAMETER_WIDTH = AIR_OFFSET + AIR_WIDTH

# Why a piece ended.
REACHED, TIME_EVENT, STALLED, DIVERGED = 0, 1, 2, 3  # DIVERGED: a step gave a state not finite

_burned_fuel_kg_s = jit(burned_fuel_kg_s)
_compressor_power_w = jit(compressor_power_w)
_turbine_power_w = jit(turbine_power_w)
_compressor_pressure_ratio = jit(compressor_pressure_ratio)


def engine_parameters(c) -> np.ndarray:
    """The constants of an ``EngineConstants`` as the kernel's row (``P_*`` columns)."""
    a = c.air
    row = np.zeros(PARAMETER_WIDTH)
    row[:P_HAS_AIR] = (
        c.pump_kg_rad,
        c.power_per_fuel_j_kg,
        c.lag_angle_rad,
        c.inertia_kgm2,
        c.transmission_efficiency,
        c.load_exponent,
        c.friction_torque_nm,
        math.nan if c.boost_time_constant_s is None else c.boost_time_constant_s,
        c.full_power_w,
    )
    # the actuator: tau 0 without a lag, the rate inf without a limit (both: the command at once)
    row[P_ACTUATOR_TAU] = c.actuator_time_constant_s or 0.0
    row[P_ACTUATOR_RATE] = math.inf if c.actuator_rate_limit_per_s is None else c.actuator_rate_limit_per_s
    if a is not None:
        row[P_HAS_AIR] = 1.0
        row[AIR_OFFSET:] = a.parameters()
    return row


@jit
def _rates(omega, power, boost, s, p, rack, k1):
    """d/dtheta of the state's columns (T .. ACTUATOR, a tuple) at the speed ``omega``, the
    power ``power``, the [limiter]'s ``boost`` and the rotor speed ``s``, with the constants
    ``p`` (``_constants``) and ``rack`` and ``k1`` held: the time derivatives of (1)-(5) and of
    the air path over omega (the actuator's x moves by ``_actuator_flow``: 0 here).

    (1) m_f = Kp F_r omega; (3) the power target from the fuel that burns (all of it without an
    air path; eta_comb(lambda) of it with one); (2) dP_e/dt = (P_e* - P_e) omega/alpha_v;
    (4), (5) J omega domega/dt = eta_tr P_e - K1 omega^k - Q_f omega; the [limiter]'s boost a
    first-order lag of P_e/P_full; the rotor tau P_c0 s ds/dt = P_t - P_c (``airpath``)."""
    q = p[AIR_OFFSET:]
    fuel = p[P_PUMP] * rack * omega
    air = p[P_HAS_AIR] != 0.0
    pi = _compressor_pressure_ratio(q, s) if air else 1.0
    burned = _burned_fuel_kg_s(q, fuel, pi, rack) if air else fuel
    # products with reciprocals, not quotients, on the chains the stages wait on (``airpath``)
    dpower = (p[P_POWER_PER_FUEL] * burned - power) * omega * (1.0 / p[P_LAG])
    law = 1.0 if p[P_LOAD_EXPONENT] == 0.0 else omega ** p[P_LOAD_EXPONENT]  # omega^0 = 1 without pow's call
    load = k1 * law + p[P_FRICTION] * omega
    domega = (p[P_ETA_TR] * power - load) * (1.0 / (p[P_INERTIA] * omega))
    inv = 1.0 / omega
    dboost = 0.0
    if p[P_BOOST_TAU] == p[P_BOOST_TAU]:  # a [limiter]
        dboost = (power / p[P_FULL_POWER] - boost) / p[P_BOOST_TAU] * inv
    drotor = turbine = compressor = 0.0
    if air:
        p_t = _turbine_power_w(q, burned, s, pi, omega)
        p_c = _compressor_power_w(q, s, pi, omega)
        drotor = (p_t - p_c) * (1.0 / (q[AIR_ROTOR_INERTIA] * s)) * inv
        turbine, compressor = p_t * inv, p_c * inv
    shaft = p[P_ETA_TR] * power * inv
    return (inv, domega * inv, dpower * inv, shaft, load * inv, fuel * inv, dboost, drotor, turbine, compressor, 0.0)


@jit
def _constants(row):
    """An engine's constants, its ``engine_parameters`` row, as a tuple. The steps take the
    constants and the state as tuples, by value: numba counts the references to an array that
    is passed to a function, an atomic increment and decrement a call, and these took half the
    time of a step when the steps took arrays."""
    r = row
    return (
        r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10], r[11], r[12], r[13], r[14],
        r[15], r[16], r[17], r[18], r[19], r[20], r[21], r[22], r[23], r[24], r[25], r[26], r[27], r[28],
    )  # fmt: skip


@jit
def _state(row):
    """An engine's state (its columns T .. ACTUATOR) as a tuple (``_constants`` says why)."""
    r = row
    return (r[0], r[1], r[2], r[3], r[4], r[5], r[6], r[7], r[8], r[9], r[10])


if (PARAMETER_WIDTH, STATE_WIDTH) != (29, 11):  # pragma: no cover - a guard for whoever adds a column
    raise ImportError("integrate: _constants and _state list 29 constants and 11 state columns: add the new one")


@jit
def _store(row, y):
    """The state y (a tuple) into ``row``."""
    for i in range(STATE_WIDTH):
        row[i] = y[i]


def engine_derivatives(omega, power_w, rack, k1, c):
    """Time derivatives of (omega, P_e) by the firing loop's right-hand side (``_rates``) at the
    speed ``omega`` and power ``power_w`` with ``rack`` held and the load constant ``k1``:
    (domega/dt, dP_e/dt, m_f, P_l + the losses). With an air path, its rotor is held at its
    steady speed at the operating point."""
    s = 0.0 if c.air is None else c.turbo_steady_speed(c.rack0, c.omega0_rad_s)
    p = tuple(float(v) for v in engine_parameters(c))
    out = _rates(float(omega), float(power_w), 0.0, s, p, float(rack), float(k1))
    return out[OMEGA] * omega, out[POWER] * omega, out[M_FUEL] * omega, out[E_LOAD] * omega


@jit
def _actuator_flow(x0, u, dt, tau, rate):
    """x(dt) of dx/dt = clip((u - x)/tau, -rate, rate) from x0, u held: at the rate limit while
    |u - x| > rate tau, then the lag's exponential approach (tau = 0: at the rate until x = u;
    rate = inf: the lag alone; both: x = u)."""
    e = u - x0
    if rate == math.inf and tau == 0.0:  # no actuator: the command at once
        return u
    if tau > 0.0:
        band = rate * tau  # inf without a rate limit
        if abs(e) > band:
            t_rate = (abs(e) - band) / rate  # time at the rate limit
            if dt <= t_rate:
                return x0 + math.copysign(rate * dt, e)
            e = math.copysign(band, e)
            dt -= t_rate
        return u - e * math.exp(-dt / tau)
    if abs(e) <= rate * dt:
        return u
    return x0 + math.copysign(rate * dt, e)


@jit
def _stage(y, d, a, p, rack, k1):
    """The rates at y + a d (the columns the rates depend on: omega, P_e, the boost, s)."""
    return _rates(
        y[OMEGA] + a * d[OMEGA], y[POWER] + a * d[POWER], y[BOOST] + a * d[BOOST], y[ROTOR] + a * d[ROTOR], p, rack, k1
    )


@jit
def _rk4_sum(y, d0, d1, d2, d3, c, i):
    """Column i of a Runge-Kutta step's end: y + c (d0 + 2 d1 + 2 d2 + d3)."""
    return y[i] + c * (d0[i] + 2.0 * d1[i] + 2.0 * d2[i] + d3[i])


@jit
def _rk4(y, p, rack, k1, h, command):
    """One classical Runge-Kutta step of length h (crank angle) from the state y (a tuple), the
    actuator moved by its exact flow over the step's time toward ``command``: the state at the
    step's end (a tuple)."""
    d0 = _rates(y[OMEGA], y[POWER], y[BOOST], y[ROTOR], p, rack, k1)
    d1 = _stage(y, d0, 0.5 * h, p, rack, k1)
    d2 = _stage(y, d1, 0.5 * h, p, rack, k1)
    d3 = _stage(y, d2, h, p, rack, k1)
    c = h / 6.0
    t = _rk4_sum(y, d0, d1, d2, d3, c, T)
    return (
        t,
        _rk4_sum(y, d0, d1, d2, d3, c, OMEGA),
        _rk4_sum(y, d0, d1, d2, d3, c, POWER),
        _rk4_sum(y, d0, d1, d2, d3, c, E_SHAFT),
        _rk4_sum(y, d0, d1, d2, d3, c, E_LOAD),
        _rk4_sum(y, d0, d1, d2, d3, c, M_FUEL),
        _rk4_sum(y, d0, d1, d2, d3, c, BOOST),
        _rk4_sum(y, d0, d1, d2, d3, c, ROTOR),
        _rk4_sum(y, d0, d1, d2, d3, c, E_TURBINE),
        _rk4_sum(y, d0, d1, d2, d3, c, E_COMPRESSOR),
        _actuator_flow(y[ACTUATOR], command, t - y[T], p[P_ACTUATOR_TAU], p[P_ACTUATOR_RATE]),
    )


@jit
def _to_time(y, p, rack, k1, h, t_stop, command):
    """The step from y that ends at t = t_stop (inside a step of length h): Newton's method on
    its length, dt/dtheta = 1/omega at its end. Returns the length and the state there."""
    sigma = min(h, max(0.0, (t_stop - y[T]) * y[OMEGA]))
    out = y
    for _ in range(8):
        out = _rk4(y, p, rack, k1, sigma, command)
        miss = t_stop - out[T]
        if abs(miss) <= 4e-16 * max(1.0, abs(t_stop)):
            break
        sigma = min(h, max(0.0, sigma + miss * out[OMEGA]))
    x = _actuator_flow(y[ACTUATOR], command, t_stop - y[T], p[P_ACTUATOR_TAU], p[P_ACTUATOR_RATE])
    return sigma, (t_stop,) + out[OMEGA:ACTUATOR] + (x,)


@jit
def _to_stall(y, p, rack, k1, h, omega_stall, command):
    """The step from y (omega above omega_stall) whose end has omega = omega_stall, inside a
    step of length h that falls below it: bisection on its length (omega is continuous in it),
    to 1e-12 of h. Returns the length and the state there."""
    lo, hi = 0.0, h
    while hi - lo > 1e-12 * h:
        mid = 0.5 * (lo + hi)
        if _rk4(y, p, rack, k1, mid, command)[OMEGA] < omega_stall:
            hi = mid
        else:
            lo = mid
    return hi, _rk4(y, p, rack, k1, hi, command)


@jit
def piece(yb, pb, rack, command, k1, theta0, theta1, grid0, dgrid, n_grid, t_stop, omega_stall, steps, rows_theta, rows_y, n0):  # fmt: skip
    """Advance one engine (state ``yb``, constants ``pb``) from crank angle theta0 to theta1 with
    ``rack`` (the fuel path's), the actuator's ``command`` and the load constant ``k1`` held, in
    place; stop early at t = t_stop or at a stall (omega < omega_stall). Writes the state at
    the grid points grid0 + j dgrid (j = 1 .. n_grid) strictly between theta0 and where it
    stopped into rows_theta, rows_y from row n0 on. Steps of at most dgrid / steps. Returns why
    it stopped (REACHED, TIME_EVENT, STALLED, DIVERGED), where (crank angle) and the next free
    row."""
    p, y = _constants(pb), _state(yb)
    n_rows = n0
    theta = theta0
    h_max = dgrid / steps
    j = math.floor((theta - grid0) / dgrid + 1e-9) + 1  # the first grid point after theta0
    while theta < theta1:
        target = grid0 + j * dgrid
        on_grid = j <= n_grid and target < theta1 - 1e-12 * dgrid
        if not on_grid:
            target = theta1
        n = max(1, math.ceil((target - theta) / h_max - 1e-9))
        h = (target - theta) / n
        for i in range(n):
            nxt = _rk4(y, p, rack, k1, h, command)
            if not (math.isfinite(nxt[T]) and math.isfinite(nxt[OMEGA]) and math.isfinite(nxt[POWER])):
                _store(yb, nxt)
                return DIVERGED, theta + h, n_rows
            status, sigma = REACHED, h
            if nxt[T] >= t_stop:
                sigma, nxt = _to_time(y, p, rack, k1, h, t_stop, command)
                status = TIME_EVENT
                if nxt[OMEGA] < omega_stall:
                    sigma, nxt = _to_stall(y, p, rack, k1, sigma, omega_stall, command)
                    status = STALLED
            elif nxt[OMEGA] < omega_stall:
                sigma, nxt = _to_stall(y, p, rack, k1, h, omega_stall, command)
                status = STALLED
            y = nxt
            if status != REACHED:
                _store(yb, y)
                return status, theta + sigma, n_rows
            theta = target if i == n - 1 else theta + h
        if on_grid:
            rows_theta[n_rows] = target
            _store(rows_y[n_rows], y)
            n_rows += 1
            j += 1
    _store(yb, y)
    return REACHED, theta1, n_rows
