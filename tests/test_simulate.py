"""dieselz simulate: the governor on the nonlinear engine (1)-(5), injections at the firings.

Reference values come from outside the module under test: the design's own closed loop (24),
closed-form steady states of (1)-(5), an independent time-domain integration with the firings
found by root finding, scipy's matrix exponential, and energy/fuel balances.

governor.droop_pct is ISO 8528-5's droop, the steady speed at no load less the speed at rated
load, % of rated speed (issue 33, item 4): the reference is the two steady speeds reached at
the end of long runs of the nonlinear engine (a full load thrown off, a full load applied),
each from the engine's dynamics and not from an equilibrium solver.
"""

import dataclasses
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _cli import run as run_cli
from click.testing import CliRunner
from conftest import OPTIONS, capture_figures, csv_rows, loop_spec, slow_except
from hypothesis import example, given, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from dieselz.cli import main
from dieselz.closedloop import simulate_step
from dieselz.errors import RequirementFailed, SpecError
from dieselz.pipeline import design
from dieselz.simulation import (
    METRICS,
    PIGovernor,
    _flow,
    check_requirements,
    engine_constants,
    engine_derivatives,
    linear_matrices,
    parse_load_profile,
    parse_requirement,
    simulate,
)
from dieselz.simulation.integrate import STEPS_PER_FIRING
from dieselz.spec import load_spec

ROOT = Path(__file__).resolve().parents[1]
SPEC = ROOT / "engines" / "5rta58.toml"
W6L20 = ROOT / "engines" / "w6l20-genset.toml"
ENGINES = sorted((ROOT / "engines").glob("*.toml"))
# the specs designed by the paper's method (the generator sets are placed)
MAIN_ENGINES = [p for p in ENGINES if load_spec(p).design.method == "cancel"]
RPM = 30.0 / np.pi


# the paper's 5RTA58 without mechanical losses: the closed forms and the oracle below are
# derived for (1)-(5) as the paper has them (engines/5rta58.toml adds 8 % losses)
PAPER = ROOT / "tests" / "data" / "5rta58-paper.toml"


@pytest.fixture(scope="module")
def spec():
    return load_spec(PAPER)


@pytest.fixture(scope="module")
def paper(spec):
    return design(spec)


def with_rack_max(spec, rack_max):
    return dataclasses.replace(spec, engine=dataclasses.replace(spec.engine, rack_max=rack_max))


# --- the model -------------------------------------------------------------------------


@pytest.mark.parametrize("path", ENGINES, ids=lambda p: p.stem)
def test_jacobian_of_the_nonlinear_engine_is_the_design_model(path):
    """Central differences of (1)-(5) at the operating point = dieselz.engine's linear model."""
    s = load_spec(path)
    d = design(s)
    c = engine_constants(s)
    a, b, p0 = linear_matrices(d.model)
    assert_allclose(p0, c.power0_w, rtol=1e-12)

    def f(x, rack, k1):  # x = [omega, P_e/P_e0]; returns d/dt of the same
        dw, dp, _, _ = engine_derivatives(x[0], x[1] * c.power0_w, rack, k1, c)
        return np.array([dw, dp / c.power0_w])

    x0 = np.array([c.omega0_rad_s, 1.0])
    k1 = c.propeller_k1_w_s3
    assert_allclose(f(x0, c.rack0, k1), 0.0, atol=1e-12)  # the operating point is an equilibrium
    jac = np.zeros((2, 2))
    for i, h in enumerate((1e-5 * c.omega0_rad_s, 1e-5)):
        e = np.zeros(2)
        e[i] = h
        jac[:, i] = (f(x0 + e, c.rack0, k1) - f(x0 - e, c.rack0, k1)) / (2 * h)
    h = 1e-5
    d_rack = (f(x0, c.rack0 + h, k1) - f(x0, c.rack0 - h, k1)) / (2 * h)
    # dK1 such that dK1 omega0^k = 1 P_e0: the load-step input of the linear model.
    dk = 1e-5 * c.power0_w / c.omega0_rad_s**c.load_exponent
    d_load = (f(x0, c.rack0, k1 + dk) - f(x0, c.rack0, k1 - dk)) / (2 * 1e-5)
    assert_allclose(jac, a, rtol=1e-7, atol=1e-9 * np.abs(a).max())
    assert_allclose(d_rack, b[:, 0], rtol=1e-7, atol=1e-9)
    assert_allclose(d_load, b[:, 1], rtol=1e-7, atol=1e-9)
    # ... which is Gp(s) (6): poles -1/T1, -1/T2 and gain Ks from the rack to the speed in rpm.
    assert_allclose(np.sort(np.linalg.eigvals(a).real), [-1 / d.model.t1_s[0], -1 / d.model.t2_s[0]], rtol=1e-9)
    assert_allclose(-np.linalg.solve(a, b[:, 0])[0] * RPM, d.model.gain_rpm_per_rack[0], rtol=1e-12)


def test_flow_is_the_matrix_exponential(paper):
    """The closed-form flow of the linear model against scipy's expm of the augmented system."""
    from scipy.linalg import expm

    a, b, _ = linear_matrices(paper.model)
    aug = np.zeros((4, 4))
    aug[:2, :2], aug[:2, 2:] = a, b
    rng = np.random.default_rng(7)
    x0, v, h = rng.normal(size=(40, 2)), rng.normal(size=(40, 2)), rng.uniform(0, 2.0, 40)
    want = np.array([(expm(aug * t) @ np.r_[x, u])[:2] for x, u, t in zip(x0, v, h)])
    got = _flow(a, b, -1 / paper.model.t1_s[0], -1 / paper.model.t2_s[0], x0, v, h)
    assert_allclose(got, want, rtol=1e-12, atol=1e-13)


def test_linear_prediction_is_the_design_closed_loop(spec, paper):
    """At t = kT the linear prediction is (24) of `dieselz design`, scaled by the step."""
    sim = simulate(spec, paper, setpoint_step_rpm=2.0, duration_s=5.0)
    x, u = simulate_step(paper.loop, sim.linear_sample_time_s.size)
    assert_allclose(sim.linear_sample_speed_rpm - 115.0, 2.0 * x, atol=1e-12)
    assert_allclose(sim.linear_sample_rack - 0.73, 2.0 * u, atol=1e-13)
    assert_allclose(np.diff(sim.linear_sample_time_s), paper.period_s[0], rtol=1e-12)


# --- equilibrium and sampling ------------------------------------------------------------


def test_equilibrium_holds_without_input(spec, paper):
    sim = simulate(spec, paper, duration_s=10.0)
    nl = sim.nonlinear
    assert np.max(np.abs(nl.speed_rpm - 115.0)) < 1e-9
    assert np.max(np.abs(nl.engine_power_w / 5963e3 - 1.0)) < 1e-11
    assert np.all(nl.firing_rack == 0.73)
    assert sim.time_at_rack_limit_s == 0.0
    assert sim.metrics.recovery_time_s == 0.0


@pytest.mark.parametrize("path", [SPEC, ROOT / "engines" / "w6l32.toml"], ids=lambda p: p.stem)
def test_injection_period_is_the_firing_interval_at_the_operating_speed(path):
    """2 pi/(N omega) for the two-stroke 5RTA58, 4 pi/(N omega) for the four-stroke W6L32."""
    s = load_spec(path)
    d = design(s)
    sim = simulate(s, d, duration_s=2.0)
    e = s.engine
    expected = (2 if e.stroke == 2 else 4) * np.pi / (e.cylinders * e.rpm / RPM)
    assert_allclose(np.diff(sim.nonlinear.firing_time_s), expected, rtol=1e-11)
    assert_allclose([sim.sampling_period_min_s, sim.sampling_period_max_s], d.firing_interval_s[0], rtol=1e-11)
    assert sim.nonlinear.firing_time_s[0] == 0.0
    assert_allclose(np.diff(sim.nonlinear.crank_angle_rad[sim.nonlinear.is_firing]), expected * e.rpm / RPM, rtol=1e-13)


def test_sampling_period_follows_the_speed(spec, paper):
    """Each firing interval is 2 pi/N rad at the speed of that interval: between the bounds."""
    sim = simulate(spec, paper, setpoint_step_rpm=-10.0, duration_s=4.0)
    nl = sim.nonlinear
    angle = 2 * np.pi / 5
    idx = np.flatnonzero(nl.is_firing)
    for k in range(idx.size - 1):
        w = nl.speed_rpm[idx[k] : idx[k + 1] + 1] / RPM
        period = nl.firing_time_s[k + 1] - nl.firing_time_s[k]
        assert angle / w.max() * (1 - 1e-9) <= period <= angle / w.min() * (1 + 1e-9)
    # The speed fell by 10 rpm, so the sampling period grew by about 115/105.
    assert_allclose(sim.sampling_period_max_s / paper.period_s[0], 115 / 104.5, rtol=0.02)


def test_time_domain_oracle(spec, paper):
    """An independent integration in time (LSODA), firings found by root finding of theta."""
    from scipy.integrate import solve_ivp

    e, m = spec.engine, spec.model
    w0, p0, J, eta = e.rpm / RPM, e.power_kw * 1e3, e.inertia_kgm2, m.transmission_efficiency
    alpha, k1 = np.radians(m.pressure_buildup_deg), eta * p0 / (e.rpm / RPM) ** 3
    r0, r1 = paper.controller.r[0]
    angle = 2 * np.pi / e.cylinders
    t_load, load = 1.0, 0.2

    def rhs(_t, y, rack, k):
        theta, w, p = y
        target = p0 * (rack / e.rack) * (w / w0)  # (1), (3)
        return [w, (eta * p - k * w**3) / (J * w), (target - p) * w / alpha]  # (4), (5), (2)

    y, t, kk, fire_t, fire_n = np.array([0.0, w0, p0]), 0.0, k1, [], []
    u = e_prev = 0.0
    for n in range(40):
        e_k = e.rpm - y[1] * RPM
        u += r0 * e_k + r1 * e_prev  # the rack stays well inside its limits here
        e_prev = e_k
        rack = e.rack + u
        fire_t.append(t)
        fire_n.append(y[1] * RPM)
        ev = lambda _t, z, *a: z[0] - (n + 1) * angle  # noqa: E731
        ev.terminal, ev.direction = True, 1
        spans = [(t, t_load), (t_load, t + 1.0)] if t < t_load < t + 0.2 else [(t, t + 1.0)]
        for a0, a1 in spans:
            kk = k1 * (1 + load) if a0 >= t_load else kk
            sol = solve_ivp(
                rhs,
                (a0, a1),
                y,
                method="LSODA",
                events=ev,
                args=(rack, kk),
                rtol=1e-11,
                atol=[1e-12, 1e-12 * w0, 1e-12 * p0],
            )
            y, t = sol.y[:, -1], sol.t[-1]
            if sol.status == 1:
                y, t = sol.y_events[0][0], sol.t_events[0][0]
                break
    sim = simulate(spec, paper, load_step=load, duration_s=fire_t[-1] + 1e-6)
    assert_allclose(sim.nonlinear.firing_time_s[:40], fire_t, rtol=0, atol=1e-8)
    assert_allclose(sim.nonlinear.firing_speed_rpm[:40], fire_n, rtol=0, atol=1e-6)
    assert max(abs(np.array(fire_n) - 115)) > 2.0  # the load step did act


@pytest.mark.parametrize("path", [PAPER, *ENGINES], ids=lambda p: p.stem)
def test_the_default_steps_a_firing_converge_at_fourth_order_within_2e_9_of_the_speed(path):
    """RK4's error falls as h^4: doubling the steps a firing from the default shrinks the change
    16-fold, so the default's own error is the change from it to twice its steps times 16/15
    (Richardson). Each shipped engine (and the paper's) in a set-point step of 10 % of its
    rated speed: that estimate is within 2e-9 of the speed, the bound ``integrate`` states."""
    spec = load_spec(path)
    d = design(spec)
    n = STEPS_PER_FIRING
    a, b, c = (
        simulate(spec, d, setpoint_step_rpm=0.1 * spec.engine.rpm, duration_s=5.0, steps_per_firing=k * n)
        for k in (1, 2, 4)
    )
    assert a.steps_per_firing == n and a.nonlinear.time_s.size == b.nonlinear.time_s.size == c.nonlinear.time_s.size
    # the output instants (t, the integral of 1/omega) within 1e-9 s over the 5 s
    assert np.max(np.abs(a.nonlinear.time_s - b.nonlinear.time_s)) * 16.0 / 15.0 < 1e-9
    first = np.abs(a.nonlinear.speed_rpm - b.nonlinear.speed_rpm)
    second = np.abs(b.nonlinear.speed_rpm - c.nonlinear.speed_rpm)
    assert 12.0 < first.max() / second.max() < 22.0  # 2^4 = 16: the fourth order
    assert np.max(first * 16.0 / 15.0 / b.nonlinear.speed_rpm) < 2e-9


# --- agreement with the linear model --------------------------------------------------------


def test_small_step_agrees_with_the_linear_model(spec, paper):
    """1 % of rated speed (1.15 rpm): measured largest |nonlinear - linear| = 0.22 % of the step.

    The remaining difference is second order (the linearisation is exact to first order):
    doubling the step doubles it as a fraction of the step.
    """
    small = simulate(spec, paper, setpoint_step_rpm=1.15, duration_s=5.0)
    assert small.max_linear_difference_basis == "set-point step"
    assert small.max_linear_difference_pct < 0.25  # measured 0.2175 %
    assert small.time_at_rack_limit_s == 0.0
    down = simulate(spec, paper, setpoint_step_rpm=-1.15, duration_s=5.0)
    assert down.max_linear_difference_pct < 0.25  # measured 0.2236 %
    double = simulate(spec, paper, setpoint_step_rpm=2.3, duration_s=5.0)
    assert_allclose(double.max_linear_difference_pct / small.max_linear_difference_pct, 2.0, rtol=0.1)
    tenth = simulate(spec, paper, setpoint_step_rpm=0.115, duration_s=5.0)
    assert_allclose(tenth.max_linear_difference_pct / small.max_linear_difference_pct, 0.1, rtol=0.1)
    # Metrics of the two responses agree too.
    assert_allclose(small.metrics.speed_deviation_rpm, small.linear_metrics.speed_deviation_rpm, rtol=0.005)
    assert abs(small.metrics.overshoot_pct - small.linear_metrics.overshoot_pct) < 0.3
    assert abs(small.metrics.steady_state_error_rpm) < 1e-5


def test_small_load_step_agrees_with_the_linear_model(spec, paper):
    sim = simulate(spec, paper, load_step=0.01, duration_s=5.0)
    assert sim.max_linear_difference_basis == "linear peak deviation"
    assert sim.max_linear_difference_pct < 0.5
    assert np.ptp(sim.nonlinear.speed_rpm[sim.nonlinear.time_s < 1.0]) < 1e-9  # nothing before t = 1 s
    # The load step is an exact time event: there is an output row at t = 1 s.
    assert np.any(sim.nonlinear.time_s == 1.0)
    k1 = engine_constants(spec).propeller_k1_w_s3
    # Two rows at the step's instant, the load before and after it (so the trace integrates).
    at = np.nonzero(sim.nonlinear.time_s == 1.0)[0]
    assert at.size == 2
    omega3 = (sim.nonlinear.speed_rpm[at] / RPM) ** 3
    assert_allclose(sim.nonlinear.load_power_w[at], [k1 * omega3[0], 1.01 * k1 * omega3[1]], rtol=1e-13)
    after = np.arange(sim.nonlinear.time_s.size) >= at[1]
    assert_allclose(
        sim.nonlinear.load_power_w[after], 1.01 * k1 * (sim.nonlinear.speed_rpm[after] / RPM) ** 3, rtol=1e-13
    )


# --- saturation and anti-windup ------------------------------------------------------------


def test_large_step_saturates_at_the_closed_form_speed(spec, paper):
    """+20 rpm asks more than full rack gives: the rack holds at 1 and the speed settles where
    (1)-(5) balance at F_r = 1, omega/omega0 = sqrt(F_r/F_r0), while the linear model (rack up
    to 1.5) reaches the set-point."""
    sim = simulate(spec, paper, setpoint_step_rpm=20.0, duration_s=20.0)
    nl = sim.nonlinear
    assert nl.rack.max() <= 1.0 and nl.rack.min() >= 0.0
    assert sim.rack_high_reached == 1.0 and sim.linear_sample_rack.max() > 1.4
    assert_allclose(nl.speed_rpm[-1], 115 * math.sqrt(1 / 0.73), rtol=1e-6)
    assert sim.metrics.steady_state_error_rpm > 0.3
    assert sim.metrics.overshoot_pct == 0.0
    assert abs(sim.linear_metrics.steady_state_error_rpm) < 1e-6
    assert sim.max_linear_difference_pct > 30


def test_rack_limiter_caps_the_rack_and_the_speed(spec, paper):
    s = with_rack_max(spec, 0.8)
    sim = simulate(s, paper, setpoint_step_rpm=10.0, duration_s=10.0)
    assert sim.nonlinear.rack.max() == 0.8
    assert_allclose(sim.nonlinear.speed_rpm[-1], 115 * math.sqrt(0.8 / 0.73), rtol=1e-5)
    assert math.isinf(sim.metrics.recovery_time_s)  # 120.4 rpm never gets within 1 % of 125


def test_governor_is_34_inside_the_limits_and_does_not_wind_up(paper):
    r0, r1 = paper.controller.r[0]
    rng = np.random.default_rng(3)
    errors = rng.normal(scale=2.0, size=200)
    free = PIGovernor(r0, r1)
    u = e_prev = 0.0
    for e in errors:  # (34): u(k) = u(k-1) + r0 e(k) + r1 e(k-1)
        u, e_prev = u + r0 * e + r1 * e_prev, e
        assert free.update(e) == pytest.approx(u, abs=1e-12)
    # 100 samples pushed against the upper limit, then the error turns: the rack leaves the
    # limit at the first sample, because the integrator held while at the limit. A free
    # integrator would have gathered 100 (r0 + r1) 10 = 0.44 of rack and stayed at the limit.
    gov = PIGovernor(r0, r1, -0.73, 0.27)
    for _ in range(100):
        assert gov.update(10.0) == 0.27  # r0 x 10 rpm = 0.40 > 0.27
    assert gov.integral == 0.0
    assert gov.update(-1.0) < 0.27
    assert gov.update(-1.0) < 0.27


def test_little_overshoot_after_leaving_a_limit(spec, paper):
    """Run against the limiter, then off it as the speed comes in: no overshoot from windup."""
    s = with_rack_max(spec, 0.8)
    sim = simulate(s, paper, setpoint_step_rpm=5.3, duration_s=10.0)  # needs rack 0.7988 < 0.8
    assert sim.time_at_rack_limit_s > 1.0 and sim.nonlinear.rack.max() == 0.8
    assert sim.nonlinear.rack[-1] < 0.8 and abs(sim.metrics.steady_state_error_rpm) < 1e-3
    assert sim.metrics.overshoot_pct < 1.0  # measured 0 %; linear, unlimited: 4.6 %
    down = simulate(spec, paper, setpoint_step_rpm=-30.0, duration_s=10.0)
    assert down.nonlinear.rack.min() == 0.0 and down.time_at_rack_limit_s > 0.2
    assert down.metrics.overshoot_pct < 1.0  # measured 0 %: no undershoot below 85 rpm
    up = simulate(spec, paper, setpoint_step_rpm=10.0, duration_s=10.0)
    assert up.time_at_rack_limit_s > 0.2
    assert up.metrics.overshoot_pct < 1.0
    assert up.metrics.recovery_time_s < 1.0  # measured 0.86 s (linear, unlimited: 0.45 s)


@settings(max_examples=12)
# up to +22 rpm: a set-point below the overspeed trip (120 % of 115 rpm, UR M3.1.2's most); the
# steady rack 0.73 (n/115)^2 meets rack_max from +0.8 rpm (0.74) to +19.6 rpm (1.0), so the
# saturated runs are still drawn
@given(step=st.floats(-40.0, 22.0), rack_max=st.floats(0.74, 1.0))
# hypothesis found it: a 1e-13 rpm step puts the run's end on an output point, which was
# written twice (the solver's point and the end event's row, the same time)
@example(step=1e-13, rack_max=1.0)
def test_rack_stays_in_its_limits_and_energy_balances(spec, paper, step, rack_max):
    sim = simulate(with_rack_max(spec, rack_max), paper, setpoint_step_rpm=step, duration_s=3.0)
    nl = sim.nonlinear
    assert nl.rack.min() >= 0.0 and nl.rack.max() <= rack_max
    assert np.all(np.diff(nl.time_s) > 0)
    assert abs(sim.energy.residual_j) < 1e-7 * sim.energy.shaft_energy_j
    assert nl.time_s[-1] == 3.0


# --- energy and fuel -------------------------------------------------------------------


def test_energy_and_fuel_balance(spec, paper):
    """(4) integrated: shaft - load = kinetic energy change, by the solver's quadrature and by
    Simpson's rule on the output; the fuel integral equals Kp F_r(k) x firing angle summed."""
    from scipy.integrate import simpson

    sim = simulate(spec, paper, setpoint_step_rpm=5.0, duration_s=6.0)
    nl, e, c = sim.nonlinear, sim.energy, engine_constants(spec)
    assert e.kinetic_energy_change_j > 1e5
    assert abs(e.residual_j) < 1e-6 * e.kinetic_energy_change_j
    net = c.transmission_efficiency * nl.engine_power_w - nl.load_power_w
    assert_allclose(simpson(net, x=nl.time_s), e.kinetic_energy_change_j, rtol=1e-5)
    w = nl.speed_rpm / RPM
    assert_allclose(0.5 * c.inertia_kgm2 * (w[-1] ** 2 - w[0] ** 2), e.kinetic_energy_change_j, rtol=1e-12)
    spans = np.diff(np.append(nl.crank_angle_rad[nl.is_firing], nl.crank_angle_rad[-1]))
    injected = np.sum(c.pump_kg_rad * nl.firing_rack * spans)
    assert_allclose(e.fuel_mass_kg, injected, rtol=1e-10)
    assert_allclose(e.injected_fuel_kg, injected, rtol=1e-12)


# --- metrics and requirements ----------------------------------------------------------


def test_load_step_metrics(spec, paper):
    sim = simulate(spec, paper, load_step=0.10)
    m = sim.metrics
    assert sim.nonlinear.speed_rpm.min() == pytest.approx(115 - m.speed_deviation_rpm, abs=1e-12)
    assert m.speed_deviation_pct == pytest.approx(100 * m.speed_deviation_rpm / 115)
    assert math.isnan(m.overshoot_pct)
    # Recovery: after it, the speed stays within 1 % of 115 rpm; just before it, it did not.
    t, n = sim.nonlinear.time_s, sim.nonlinear.speed_rpm
    t_rec = 1.0 + m.recovery_time_s
    assert np.all(np.abs(n[t > t_rec + 1e-9] - 115) <= 1.15)
    assert np.any(np.abs(n[(t < t_rec) & (t > t_rec - 0.02)] - 115) > 1.15)
    assert 0.3 < m.recovery_time_s < 5.0 and m.speed_deviation_pct < 10.0
    assert sim.sampling_period_max_s > sim.firing_interval_s  # slower after the load step


def test_requirement_parsing():
    r = parse_requirement(" recovery_time_s <= 5 ")
    assert (r.column, r.op, r.limit) == ("recovery_time_s", "<=", 5.0)
    assert parse_requirement("speed_deviation_pct>-1e-3").limit == -1e-3
    for bad in ("recovery_time_s = 5", "recovery_time_s <= five", "<= 5", "recovery_time_s <=", ""):
        with pytest.raises(SpecError):
            parse_requirement(bad)
    with pytest.raises(SpecError, match="unknown"):
        parse_requirement("settling_time_s<=5")
    values = dict.fromkeys(METRICS, 1.0)
    check_requirements([parse_requirement("recovery_time_s<=5")], values)
    with pytest.raises(RequirementFailed, match="not within the run"):
        check_requirements([parse_requirement("recovery_time_s<=5")], values | {"recovery_time_s": math.inf})
    with pytest.raises(RequirementFailed) as info:  # every violated gate is listed
        check_requirements(
            [parse_requirement("speed_deviation_pct<0.5"), parse_requirement("rack_high_reached>=2")], values
        )
    assert "speed_deviation_pct" in str(info.value) and "rack_high_reached" in str(info.value)
    with pytest.raises(SpecError, match="^requirement 'overshoot_pct <= 5': overshoot_pct is not defined"):
        check_requirements([parse_requirement("overshoot_pct<=5")], values | {"overshoot_pct": math.nan})


def test_bad_inputs_are_spec_errors(spec, paper):
    with pytest.raises(SpecError) as info:
        simulate(spec, paper, setpoint_step_rpm=-200.0, load_step=-1.0, duration_s=0.0)
    # the library names its parameters (the CLI maps them to its options, tested below)
    keys = {p.split(":")[0] for p in info.value.problems}
    assert {"setpoint_step_rpm", "load_step", "duration_s"} <= keys and "--" not in str(info.value)
    with pytest.raises(SpecError, match="^setpoint_step_rpm and load_step: give one disturbance"):
        simulate(spec, paper, setpoint_step_rpm=2.0, load_step=0.1)
    with pytest.raises(SpecError, match="^load_profile: give it alone") as info:
        simulate(spec, paper, load_step=0.1, load_profile=((0.0, 0.5), (1.0, 1.0)))
    assert "without setpoint_step_rpm or load_step" in str(info.value) and "--" not in str(info.value)
    with pytest.raises(SpecError, match="^load_profile: entry 2 of 2"):
        parse_load_profile("0:0.5,1:x")


# --- CLI -------------------------------------------------------------------------------


def run(*args):
    return CliRunner().invoke(main, ["simulate", str(SPEC), *args], catch_exceptions=False)


def test_cli_json_and_files(tmp_path):
    res = run("--setpoint-step", "2", "--json", "--out", str(tmp_path))
    assert res.exit_code == 0, res.stderr
    rep = json.loads(res.stdout)
    assert rep["inputs"]["setpoint_rpm"] == 117.0
    assert set(METRICS) <= set(rep["metrics"])
    assert rep["metrics"]["max_linear_difference_pct"] < 1.0
    assert rep["governor"]["anti_windup"].startswith("conditional integration")
    assert sorted(Path(f).name for f in rep["files"]) == ["sim.csv", "sim.png"]
    png = (tmp_path / "sim.png").read_bytes()
    assert png.startswith(b"\x89PNG\r\n\x1a\n") and b"Software" not in png
    lines = (tmp_path / "sim.csv").read_text().splitlines()
    assert lines[0].split(",")[:3] == ["time_s", "crank_angle_deg", "speed_rpm"]
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    assert rows[0, 0] == 0.0 and rows[-1, 0] == 10.0
    assert int(rows[:, -1].sum()) == rep["metrics"]["firings"]
    assert "wrote" in res.stderr and "wrote" not in res.stdout


def test_cli_requirements_gate_the_exit_code(tmp_path):
    ok = run(
        "--load-step",
        "0.10",
        "--no-plots",
        "--out",
        str(tmp_path),
        "--require",
        "speed_deviation_pct<=10",
        "--require",
        "recovery_time_s<=5",
    )
    assert ok.exit_code == 0, ok.stderr
    assert "peak speed deviation" in ok.stdout
    assert not (tmp_path / "sim.png").exists() and (tmp_path / "sim.csv").exists()
    bad = run("--load-step", "0.10", "--no-plots", "--out", str(tmp_path), "--require", "recovery_time_s<=0.1")
    assert bad.exit_code == 1
    assert "recovery_time_s" in bad.stderr and "peak speed deviation" in bad.stdout
    for expr in ("recovery_time_s=5", "nonsense<=1"):
        res = run("--no-plots", "--out", str(tmp_path), "--require", expr)
        assert res.exit_code == 2 and "--require" in res.stderr


def test_cli_bad_options_exit_2(tmp_path):
    """The library's parameter names come out as the options the user typed."""
    res = run("--setpoint-step", "2", "--load-step", "0.1", "--out", str(tmp_path))
    assert res.exit_code == 2 and "--setpoint-step and --load-step: give one disturbance" in res.stderr
    res = run("--duration", "-1", "--out", str(tmp_path))
    assert res.exit_code == 2 and "error: --duration: must be > 0 s" in res.stderr and "duration_s" not in res.stderr
    res = run("--load-profile", "0:0.5,1:1", "--load-step", "0.1", "--out", str(tmp_path))
    assert res.exit_code == 2 and "--load-profile: give it alone" in res.stderr and "or --load-step" in res.stderr
    res = run("--load-profile", "0:0.5,1:x", "--out", str(tmp_path))
    assert res.exit_code == 2 and "error: --load-profile: entry 2 of 2" in res.stderr


def test_maths_does_not_import_matplotlib():
    code = "import sys, dieselz.simulation; print('matplotlib' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "False"


@pytest.mark.parametrize(
    "path", slow_except(MAIN_ENGINES, {"5rta58", "6s60mcc"}, key=lambda p: p.stem), ids=lambda p: p.stem
)
def test_small_step_agrees_with_the_linear_prediction_for_every_option(path):
    """A set-point step of 0.1 % of the speed on the nonlinear engine, for every combination
    of the options: within 0.25 % of the step of the linear prediction, which at the samples
    is the design's own closed loop (24) on the same loop."""
    for measurement, delay, inj in OPTIONS:
        s = loop_spec(path, measurement, delay, inj)
        d = design(s)
        step = 1e-3 * s.engine.rpm
        sim = simulate(s, d, setpoint_step_rpm=step, duration_s=3.0)
        assert sim.max_linear_difference_pct < 0.25, (measurement, delay, inj)
        assert sim.time_at_rack_limit_s == 0.0
        x, u = simulate_step(d.loop, sim.linear_sample_time_s.size)
        assert_allclose(sim.linear_sample_speed_rpm - s.engine.rpm, step * x, atol=1e-9 * step)
        assert_allclose(sim.linear_sample_rack - s.engine.rack, step * u, atol=1e-12)


def test_nonlinear_mean_measurement_is_the_crank_angle_over_the_interval():
    """The governor's reading at firing k is the firing angle over t_k - t_{k-1}."""
    s = loop_spec(SPEC, "mean", 0)
    sim = simulate(s, setpoint_step_rpm=2.0, duration_s=1.0)
    nl = sim.nonlinear
    angle = 2 * np.pi / s.engine.cylinders
    want = angle / np.diff(nl.firing_time_s) * 30.0 / np.pi
    assert_allclose(nl.firing_speed_rpm[1:], want, rtol=1e-13)


def test_nonlinear_delays_hold_the_rack():
    """Computation delay d: the rack in force from firing k (no injection delay) is the one
    computed at firing k - d; an injection delay shifts the switch by its crank angle."""
    s = loop_spec(SPEC, "instant", 2)
    sim = simulate(s, setpoint_step_rpm=2.0, duration_s=1.0)
    nl = sim.nonlinear
    in_force = nl.rack[nl.is_firing]
    assert_allclose(in_force[2:], nl.firing_rack[:-2], rtol=0, atol=0)
    assert_allclose(in_force[:2], s.engine.rack)
    s = loop_spec(SPEC, "instant", 0, injection_deg=30.0)
    sim = simulate(s, setpoint_step_rpm=2.0, duration_s=1.0)
    nl = sim.nonlinear
    theta = np.degrees(nl.crank_angle_rad)
    k = 3
    start = k * 72.0
    racks = nl.rack[(theta >= start) & (theta < start + 72.0)]
    switch = theta[(theta >= start) & (theta < start + 72.0)][np.argmax(racks == nl.firing_rack[k])]
    assert_allclose(switch, start + 30.0, atol=1e-9)


def test_rack_statistics_are_of_the_rack_in_force():
    """With two firings of computation delay, the last two racks computed never reach the
    pump within the run: the statistics are of those that did."""
    s = loop_spec(SPEC, "instant", 2)
    sim = simulate(s, setpoint_step_rpm=20.0, duration_s=1.0)
    took_effect = np.concatenate([[s.engine.rack], sim.nonlinear.firing_rack[:-2]])
    assert sim.rack_high_reached == took_effect.max()
    assert sim.rack_low_reached == took_effect.min()


# simulate refuses a governor designed for another rate than it is run at
def test_simulate_refuses_a_period_other_than_the_firing_interval(tmp_path):
    res = run_cli("simulate", SPEC, "--setpoint-step", "2", "--period", "0.5", "--no-plots", "--out", tmp_path)
    assert res.exit_code == 2
    assert "--period" in res.stderr and "firing" in res.stderr
    assert not (tmp_path / "sim.csv").exists()


# simulate's metrics mean what they say; a passing --require says so
def test_simulate_metrics_for_a_setpoint_step(tmp_path):
    res = run_cli(
        "simulate",
        SPEC,
        "--setpoint-step",
        "20",
        "--duration",
        "6",
        "--json",
        "--no-plots",
        "--out",
        tmp_path,
        "--require",
        "overshoot_pct<=10",
    )
    assert res.exit_code == 0, res.output
    m = json.loads(res.stdout)["metrics"]
    assert m["speed_change_rpm"] > 15  # how far the speed moved: the step
    assert m["speed_deviation_rpm"] is None  # a set-point step has no disturbance to deviate from
    assert "all 1 requirement(s) hold" in res.stderr
    bad = run_cli(
        "simulate",
        SPEC,
        "--setpoint-step",
        "20",
        "--no-plots",
        "--out",
        tmp_path,
        "--require",
        "speed_deviation_pct<=10",
    )
    assert bad.exit_code == 2 and "not defined for this run" in bad.stderr


# the 5RTA58's figures (engines/5rta58.toml), for the hand computation of its stall
RPM_5RTA58, POWER_KW_5RTA58, RACK_5RTA58, INERTIA_5RTA58, ETA_5RTA58 = 115.0, 5963.0, 0.73, 68504.8, 0.98
GENSET = ROOT / "engines" / "w6l20-genset.toml"
TEXT = SPEC.read_text()


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def _load_step_limit():
    """The load step (fraction of K1) above which the 5RTA58 stalls within one firing whatever
    the governor does: from omega0 down to 30 % of it the shaft power is at most eta P0/rack0
    (full rack), the load at least (1 + x) K1 (0.3 omega0)^3 with K1 omega0^3 = eta P0, so the
    kinetic energy J omega0^2 (1 - 0.09)/2 is gone within one firing 2 pi/(5 omega0) once
    (1 + x) 0.027 eta P0 - eta P0/0.73 reaches it over that time."""
    omega0 = RPM_5RTA58 * 2 * math.pi / 60
    p0 = POWER_KW_5RTA58 * 1e3
    energy = 0.5 * INERTIA_5RTA58 * omega0**2 * (1 - 0.3**2)
    firing = 2 * math.pi / (5 * omega0)
    return (energy / firing + ETA_5RTA58 * p0 / RACK_5RTA58) / (0.3**3 * ETA_5RTA58 * p0) - 1


@pytest.mark.parametrize(
    "args, option",
    [
        (["--load-step", "1e6"], "--load-step"),
        (["--load-step", f"{1.01 * _load_step_limit():.6g}"], "--load-step"),
        (["--setpoint-step", "1e6"], "--setpoint-step"),
        (["--setpoint-step", "23.1"], "--setpoint-step"),  # 138.1 rpm: above 120 % of 115 rpm
        (["--setpoint-step", "-80.6"], "--setpoint-step"),  # 34.4 rpm: below the 30 % stall cut-off
    ],
)
def test_a_step_outside_the_physical_range_is_refused(tmp_path, args, option):
    res = run_cli("simulate", PAPER, *args, "--out", tmp_path / "out", "--no-plots")
    assert res.exit_code == 2, res.output
    assert res.stderr.startswith(f"dieselz: error: {option}:")
    assert not (tmp_path / "out").exists()


@pytest.mark.parametrize(
    "spec, args",
    [
        (SPEC, ["--load-step", f"{0.99 * _load_step_limit():.6g}"]),
        (SPEC, ["--setpoint-step", "22.9"]),  # 137.9 rpm, below the 120 % trip
        (SPEC, ["--setpoint-step", "-80.4"]),
        (GENSET, ["--load-step", "0.5"]),  # a stall over seconds: a run to report
    ],
)
def test_a_step_inside_it_still_runs(tmp_path, spec, args):
    res = run_cli("simulate", spec, *args, "--out", tmp_path / "out", "--no-plots", "--duration", "3")
    assert res.exit_code == 0, res.output


def test_the_spec_s_own_overspeed_trip_bounds_the_set_point(tmp_path):
    path = write(tmp_path, "trip.toml", TEXT + "\n[check]\noverspeed_trip_pct = 110.0\n")
    res = run_cli("simulate", path, "--setpoint-step", "12", "--out", tmp_path / "out", "--no-plots")
    assert res.exit_code == 2 and "check.overspeed_trip_pct" in res.stderr  # 127 rpm > 126.5 rpm


def test_a_gate_on_an_undefined_metric_is_refused_before_any_file(tmp_path):
    out = tmp_path / "out"
    res = run_cli("simulate", SPEC, "--load-step", "0.1", "--require", "overshoot_pct<=5", "--out", out)
    assert (
        res.exit_code == 2 and "--require 'overshoot_pct <= 5': overshoot_pct is not defined for this run" in res.stderr
    )
    assert not out.exists()
    res = run_cli("simulate", SPEC, "--setpoint-step", "2", "--require", "speed_deviation_pct<=5", "--out", out)
    assert res.exit_code == 2 and "speed_deviation_pct is not defined" in res.stderr
    assert not out.exists()


def test_simulate_reports_a_stall_in_words_and_on_the_figure(monkeypatch, tmp_path):
    import dieselz.plots.simulation as plots

    figs = capture_figures(monkeypatch, plots)
    res = run_cli("simulate", W6L20, "--load-step", "0.5", "--out", tmp_path / "o")
    assert res.exit_code == 0, res.output
    trace = csv_rows((tmp_path / "o" / "sim.csv").read_text())
    t_end, speed_end = float(trace[-1]["time_s"]), float(trace[-1]["speed_rpm"])
    rpm0 = float(trace[0]["setpoint_rpm"])
    assert speed_end <= 0.3 * rpm0 + 1e-6 * rpm0  # the run ended on the stall
    assert f"STALLED at t = {t_end:.3g} s" in res.stdout
    recovery = [ln for ln in res.stdout.splitlines() if ln.strip().startswith("recovery to")][0]
    assert "stalled" in recovery and "not within the run" not in recovery.split("stalled")[0]
    fig = figs[0]
    ax_n, ax_r, ax_z, ax_t = fig.axes
    assert "STALLED" in ax_n.get_title() and "in not within" not in ax_n.get_title()
    for ax in (ax_n, ax_r):  # a vertical line at the stall
        assert any(
            np.allclose(ln.get_xdata(), t_end, rtol=0, atol=1e-9 * t_end)
            for ln in ax.get_lines()
            if len(ln.get_xdata()) == 2
        ), ax
        assert ax.get_xlim()[1] > t_end  # not hidden on the frame
    assert any("stalled" in lab for lab in ax_n.get_legend_handles_labels()[1])
    assert ax_t.get_ylim()[0] >= 0.0  # no negative sampling period


GENSETS = sorted((ROOT / "engines").glob("*-genset.toml"))


def with_droop(path):
    """The shipped spec, with 3 % droop where it ships isochronous, and without its air path: the
    droop is a steady state's, and a set with a turbocharger cannot take full load in one step
    (the builders' limit), which the no-load-to-rated run here applies."""
    s = dataclasses.replace(load_spec(path), turbocharger=None)
    if not s.governor.droop_pct:
        s = dataclasses.replace(s, governor=dataclasses.replace(s.governor, droop_pct=3.0))
    return s


def settled_speed_rpm(spec, start_load, end_load, duration_s=10.0):
    """The speed at the end of a run stepping the load from ``start_load`` to ``end_load`` at
    t = 1 s, checked steady over its last 2 s."""
    sim = simulate(spec, load_profile=((0.0, start_load), (1.0, end_load)), duration_s=duration_s)
    t, n = sim.nonlinear.time_s, sim.nonlinear.speed_rpm
    assert np.ptp(n[t > t[-1] - 2.0]) < 1e-9 * spec.engine.rpm, "not settled"
    return float(n[-1])


@pytest.mark.parametrize(
    "path", slow_except(GENSETS, {"w6l20-genset", "man6l2131-genset"}, key=lambda p: p.stem), ids=lambda p: p.stem
)
def test_droop_pct_is_the_no_load_to_rated_speed_change(path):
    """On main the MAN set's 4 % measured 3.225 %: the droop was per unit of rack travel, and
    the losses keep the no-load rack above 0."""
    spec = with_droop(path)
    no_load = settled_speed_rpm(spec, 1.0, 0.0)
    rated = settled_speed_rpm(spec, 0.0, 1.0)
    assert_allclose(rated, spec.engine.rpm, rtol=1e-12)  # the rated load at the set-point
    assert_allclose((no_load - rated) / spec.engine.rpm * 100.0, spec.governor.droop_pct, rtol=1e-9)


# --- the batched firing loop ---------------------------------------------------------------


def _batch_entry(spec, load_step, t_end):
    """One engine of ``run_batch``: its constants, a fresh runtime governor of its design, the
    set-point, a load step at 1 s, the operating point, and the end."""
    from dieselz.governor import governor_for

    c = engine_constants(spec)
    gov = governor_for(design(spec).controller, c.rack_min - c.rack0, c.rack_max - c.rack0)
    return (c, gov, c.rpm0, [(1.0, c.propeller_k1_w_s3 * (1.0 + load_step))], None, None, t_end)


def test_a_batch_of_engines_runs_each_as_it_runs_alone():
    """Engines of every kind in one batch (the paper's PI on a two-stroke, RST governors of
    several orders, an air path, mean measurement with delays, a droop) each give the run
    they give alone, to 1e-9 rpm: nothing crosses between the engines of a batch."""
    from dieselz.simulation.run import run_batch

    specs = [
        (load_spec(SPEC), 0.1, 3.0),
        (load_spec(W6L20), 0.3, 2.5),
        (loop_spec(W6L20, "mean", 1, injection_deg=25.0), -0.2, 3.5),
        (load_spec(ROOT / "engines" / "man6l2131-genset.toml"), 0.2, 2.0),
        (load_spec(ROOT / "engines" / "cat3516-genset.toml"), 0.25, 1.5),
    ]
    together = run_batch([_batch_entry(*s) for s in specs])
    for s, got in zip(specs, together):
        alone = run_batch([_batch_entry(*s)])[0]
        assert got[0].time_s.size == alone[0].time_s.size
        assert np.max(np.abs(got[0].speed_rpm - alone[0].speed_rpm)) <= 1e-9
        assert np.array_equal(got[0].firing_time_s, alone[0].firing_time_s)
        assert got[0].time_s[-1] == s[2]  # each ran to its own end


# --- the fuel actuator ([actuator]) -----------------------------------------------------------


def with_actuator(spec, time_constant_s=None, rate_limit_per_s=None):
    from dieselz.spec import Actuator

    return dataclasses.replace(spec, actuator=Actuator(time_constant_s, rate_limit_per_s))


@pytest.mark.parametrize("path", ENGINES, ids=lambda p: p.stem)
def test_small_step_with_an_actuator_agrees_with_the_design_model(path):
    """Every shipped engine with a 50 ms actuator lag (a typical electric actuator, spec.Actuator):
    a set-point step of 0.1 % of the speed on the nonlinear engine, whose actuator is integrated
    in continuous time and sampled by the pump at the firings, agrees to 0.25 % of the step with
    the linear prediction, which at the samples is the design's own closed loop on the plant with
    (1 - a)/(z - a); a rate limit never reached changes nothing. The step is 0.01 % of the speed:
    a placed governor cancels the actuator's pole, its gain 1/(1 - a) times higher (10.5 on the
    CAT 3516 at T = 5 ms), and its command would reach the rack's limits at 0.1 %."""
    s = with_actuator(load_spec(path), 0.05)
    d = design(s)
    assert int(d.plant.order[0]) == 3
    step = 1e-4 * s.engine.rpm
    sim = simulate(s, d, setpoint_step_rpm=step, duration_s=3.0)
    assert sim.max_linear_difference_pct < 0.25
    c = engine_constants(s)
    assert c.rack_min < sim.nonlinear.firing_rack.min() and sim.nonlinear.firing_rack.max() < c.rack_max
    x, u = simulate_step(d.loop, sim.linear_sample_time_s.size)
    assert_allclose(sim.linear_sample_speed_rpm - s.engine.rpm, step * x, atol=1e-9 * step)
    assert_allclose(sim.linear_sample_rack - s.engine.rack, step * u, atol=1e-12)
    fast = simulate(with_actuator(s, 0.05, 1000.0), d, setpoint_step_rpm=step, duration_s=3.0)
    assert_allclose(fast.nonlinear.speed_rpm, sim.nonlinear.speed_rpm, rtol=0, atol=0)


@pytest.mark.parametrize("measurement,delay,inj", [("mean", 1, 30.0), ("instant", 2, 0.0), ("mean", 0, 30.0)])
@pytest.mark.parametrize("lag", [0.05, None], ids=["lag", "rate-only"])
def test_small_step_with_an_actuator_and_the_loop_options(measurement, delay, inj, lag):
    """The actuator behind the computation delay and before the injection delay, with either
    measurement; a rate limit alone (2 travels/s, never reached by a 0.1 % step) is one firing
    of delay in the linear model (a = 0)."""
    s = with_actuator(loop_spec(SPEC, measurement, delay, inj), lag, None if lag else 2.0)
    d = design(s)
    step = 1e-3 * s.engine.rpm
    sim = simulate(s, d, setpoint_step_rpm=step, duration_s=3.0)
    assert sim.max_linear_difference_pct < 0.25
    if lag is None:
        assert float(d.plant.actuator_pole[0]) == 0.0


def test_the_rate_limit_limits_the_rack_and_the_lag_follows_an_independent_integration():
    """A large set-point step (5 % of the speed) with a 50 ms lag and 0.2 travels/s: measured from
    the trajectory, dx/dt never exceeds the limit and reaches it; the actuator's position at
    each firing is that of dx/dt = clip((u - x)/tau, -R, R) integrated by scipy (DOP853) from
    the command held over each firing interval; and the pump's rack in force is that position."""
    from scipy.integrate import solve_ivp

    tau, rate = 0.05, 0.2
    s = with_actuator(load_spec(SPEC), tau, rate)
    sim = simulate(s, setpoint_step_rpm=0.05 * s.engine.rpm, duration_s=4.0)
    nl = sim.nonlinear
    t, x = nl.time_s, nl.actuator
    dt = np.diff(t)
    keep = dt > 1e-9
    slope = np.diff(x)[keep] / dt[keep]
    assert np.max(np.abs(slope)) <= rate * (1 + 1e-9)
    assert np.max(np.abs(slope)) >= rate * (1 - 1e-6)  # the limit binds
    fire_t = nl.firing_time_s
    at_fire = x[nl.is_firing]
    position = float(s.engine.rack)
    for k in range(fire_t.size - 1):
        u = nl.firing_rack[k]  # no computation delay: the command from firing k on
        sol = solve_ivp(
            lambda _t, y: [np.clip((u - y[0]) / tau, -rate, rate)],
            (fire_t[k], fire_t[k + 1]),
            [position],
            method="DOP853",
            rtol=1e-12,
            atol=1e-14,
            max_step=(fire_t[k + 1] - fire_t[k]) / 50,
        )
        position = float(sol.y[0, -1])
        assert abs(at_fire[k + 1] - position) <= 1e-8, k
        position = float(at_fire[k + 1])  # each interval from the kernel's own start
    assert_allclose(nl.rack[nl.is_firing], at_fire, rtol=0, atol=0)
    # without the limit, the lag alone moves the rack faster than it
    lag_only = simulate(with_actuator(load_spec(SPEC), tau), setpoint_step_rpm=0.05 * s.engine.rpm, duration_s=4.0)
    free = lag_only.nonlinear
    gap = np.diff(free.time_s) > 1e-9
    assert np.max(np.abs(np.diff(free.actuator)[gap] / np.diff(free.time_s)[gap])) > 2.0 * rate


def test_without_an_actuator_the_rack_is_the_paper_instant_one(spec, paper):
    """No [actuator]: no actuator trace, the plant of the paper's order, and the rack in force
    at each firing the one computed there (the paper's instant rack)."""
    sim = simulate(spec, paper, setpoint_step_rpm=2.0, duration_s=1.0)
    assert sim.nonlinear.actuator is None
    assert np.isnan(paper.plant.actuator_pole[0]) and int(paper.plant.order[0]) == 2
    assert_allclose(sim.nonlinear.rack[sim.nonlinear.is_firing], sim.nonlinear.firing_rack, rtol=0, atol=0)


def test_every_firing_interval_has_its_grid_rows_and_no_more():
    """Each firing interval of a long run with an injection delay (the pump's rack changing
    inside the interval) has its firing row, the points - 1 grid rows and the row where the
    new rack takes over, and two more where a load step falls; the UR M3.2 sequence of the
    W6L20 set at 10 deg once overflowed the compiled loop's buffers (the grid is now counted
    a firing interval, and a call stops before its buffers could be too small)."""
    from dieselz.simulation import POINTS_PER_FIRING

    s = loop_spec(W6L20, "instant", 0, injection_deg=10.0)
    profile = ((0.0, 0.0), (1.0, 0.5), (16.0, 1.0), (31.0, 0.0))
    sim = simulate(s, load_profile=profile, duration_s=46.0)
    per_interval = np.diff(np.flatnonzero(sim.nonlinear.is_firing))
    with_step = np.searchsorted(sim.nonlinear.firing_time_s, [t for t, _ in profile[1:]]) - 1
    assert set(per_interval[with_step].tolist()) == {POINTS_PER_FIRING + 3}
    assert set(np.delete(per_interval, with_step).tolist()) == {POINTS_PER_FIRING + 1}
    assert sim.nonlinear.time_s[-1] == 46.0


def test_the_compiled_loops_cache_is_keyed_to_every_source_it_compiles(tmp_path, monkeypatch):
    """An edit to the air path's formulas (another file than the loop's) names another cache
    directory, so numba compiles the loop again rather than run the old machine code."""
    import shutil

    from dieselz.simulation import _jit

    package = tmp_path / "dieselz"
    for name in _jit._SOURCES:
        (package / name).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy(_jit._PACKAGE / name, package / name)
    monkeypatch.setattr(_jit, "_PACKAGE", package)
    assert _jit._key() == _jit.CACHE_DIR.name.removeprefix("numba-")
    airpath = package / "airpath.py"
    airpath.write_text(airpath.read_text().replace("STOICHIOMETRIC_AFR = 14.5", "STOICHIOMETRIC_AFR = 14.6"))
    assert _jit._key() != _jit.CACHE_DIR.name.removeprefix("numba-")
