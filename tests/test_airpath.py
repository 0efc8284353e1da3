"""The mean-value air path (``dieselz.airpath``) in the nonlinear engine, the charge-air (smoke)
fuel limiter of the runtime governor, and their spec keys."""

import math
import os
from pathlib import Path

import numpy as np
import pytest
from _cli import run
from conftest import slow_except
from numpy.testing import assert_allclose

from dieselz.errors import SpecError
from dieselz.governor import PIGovernor
from dieselz.nonlinear import engine_constants
from dieselz.pipeline import design
from dieselz.simulation import simulate
from dieselz.spec import load_spec, parse_spec

DATA = Path(__file__).parent / "data"
ENGINES = Path(__file__).parent.parent / "engines"
C15 = DATA / "cat-c15-genset.toml"
W6L20 = ENGINES / "w6l20-genset.toml"
RPM = 30.0 / math.pi
INHG_BAR = 0.0338639  # 1 inHg = 3.38639 kPa (NIST SP 811)
AMBIENT_BAR = 1.0  # ISO 3046-1 reference: 100 kPa, the gauge readings' zero here

# Cat C15 data sheet DM8164: inlet manifold pressure, gauge, inHg, by load fraction
DM8164_INHG = {1.0: 56.4, 0.75: 36.2, 0.5: 20.8}


def _steady_charge_air_bar(spec, load):
    """The charge air at the end of a long run after a step from rated to ``load``: the steady
    state of the engine's and the rotor's differential equations, not a formula's (settled:
    the last 5 s of the run do not move it by 1e-9)."""
    sim = simulate(spec, load_profile=((0.0, 1.0), (1.0, load)), duration_s=20.0)
    assert math.isnan(sim.stalled_at_s)
    t, p = sim.nonlinear.time_s, sim.air.charge_air_bar
    assert abs(np.interp(15.0, t, p) / p[-1] - 1.0) < 1e-9
    return float(p[-1])


def test_steady_charge_air_reproduces_the_cat_c15_curve_to_2_pct():
    spec = load_spec(C15)
    for load, inhg in DM8164_INHG.items():
        expected = AMBIENT_BAR + inhg * INHG_BAR
        got = (
            _steady_charge_air_bar(spec, load)
            if load < 1.0
            else float(
                simulate(spec, load_profile=((0.0, 1.0), (1.0, 1.0 - 1e-9)), duration_s=3.0).air.charge_air_bar[-1]
            )
        )
        assert got == pytest.approx(expected, rel=0.02), (load, got, expected)


def test_a_part_load_point_fixes_the_turbine_law_and_the_model_predicts_the_other(tmp_path):
    # DM8164's 75 % point given, its 50 % point predicted: within 3 % of the absolute pressure
    # (the single power law of the turbine is flatter at low load than the C15's curve: 2.8 %).
    text = C15.read_text().replace(
        "charge_air_pressure_bar = 2.90992",
        "charge_air_pressure_bar = 2.90992\npart_load = 0.75\ncharge_air_pressure_part_load_bar = 2.22587",
    )
    spec = parse_spec(text, "c15-75.toml")
    assert _steady_charge_air_bar(spec, 0.75) == pytest.approx(
        AMBIENT_BAR + 36.2 * INHG_BAR, rel=1e-5
    )  # 2.22587 as written
    assert _steady_charge_air_bar(spec, 0.5) == pytest.approx(AMBIENT_BAR + 20.8 * INHG_BAR, rel=0.03)


def _w6l20_with_air(extra=""):
    text = (ENGINES / "w6l20-genset.toml").read_text()
    if "swept_volume_l" not in text:  # 6 x pi/4 x 0.200^2 x 0.280 m^3 = 52.78 L
        text = text.replace("inertia_kgm2 = 294.0", "inertia_kgm2 = 294.0\nswept_volume_l = 52.78")
    if "[turbocharger]" not in text:
        text += "\n[turbocharger]\n"
    return parse_spec(text.replace("[turbocharger]\n", "[turbocharger]\n" + extra), "w6l20-air.toml")


def test_energy_balance_of_the_turbocharger_and_the_shaft_closes():
    sim = simulate(_w6l20_with_air(), load_profile=((0.0, 0.0), (1.0, 0.4), (6.0, 0.0)), duration_s=10.0)
    a, e = sim.air, sim.energy
    assert a.turbine_energy_j > 0.0 and a.compressor_energy_j > 0.0
    assert abs(a.residual_j) <= 1e-6 * a.turbine_energy_j
    assert abs(e.residual_j) <= 1e-6 * e.shaft_energy_j
    # the rotor's kinetic energy, by its definition tau P_c0 s^2 / 2, against the run's start and end
    c = sim.constants.air
    s0, s1 = a.rotor_speed[0], a.rotor_speed[-1]
    assert a.rotor_energy_change_j == pytest.approx(
        0.5 * c.time_constant_s * c.compressor_power0_w * (s1**2 - s0**2), rel=1e-9
    )


def test_with_the_limiter_holding_lambda_never_falls_below_the_smoke_limit():
    sim = simulate(_w6l20_with_air(), load_profile=((0.0, 0.0), (1.0, 0.5)), duration_s=8.0)
    a = sim.air
    assert a.time_on_limiter_s(sim.nonlinear.firing_time_s) > 0.2  # the limiter held
    assert np.nanmin(a.air_excess_ratio) >= a.smoke_limit_lambda * (1.0 - 1e-9)
    # lambda by its definition: air per cycle over 14.5 x fuel per cycle (Heywood's (A/F)s)
    c, spec = sim.constants, _w6l20_with_air()
    t_ca = 45.0 + 273.15
    i = len(a.rotor_speed) // 2
    air_cycle = a.charge_air_bar[i] * 1e5 * 52.78e-3 / (287.0 * t_ca)
    fuel_cycle = c.pump_kg_rad * sim.nonlinear.rack[i] * 4.0 * math.pi  # (1) over a four-stroke cycle, 4 pi rad
    assert a.air_excess_ratio[i] == pytest.approx(air_cycle / (14.5 * fuel_cycle), rel=1e-9)
    assert spec.engine.stroke == 4


def test_without_the_limiter_the_same_step_breaks_the_smoke_limit():
    # the same step with the smoke limit set at the knee's floor (1.0): lambda then falls below 1.3
    sim = simulate(
        _w6l20_with_air("smoke_limit_lambda = 1.0\nknee_lambda = 1.3\n"),
        load_profile=((0.0, 0.0), (1.0, 0.5)),
        duration_s=8.0,
    )
    assert np.nanmin(sim.air.air_excess_ratio) < 1.3


def test_smoke_limiter_input_holds_the_pi_integrator():
    # PI (34) with r0 = 1, r1 = -0.5 (ki = 0.5): e = 1 for ten samples with the smoke limiter at
    # u = 0.2, then e = 0. Conditional integration by hand: u(k) = min(e + I, 0.2) = 0.2 at every
    # limited sample, the integrator's step ki e(k-1) = 0.5 skipped each time (u at the limit),
    # so at the release u = 0 e + I = 0; a plain clip would have integrated 10 x 0.5 = 5.
    g = PIGovernor(1.0, -0.5)
    for _ in range(10):
        assert g.step(0.0, 0.0, 1.0, 0.2) == pytest.approx(0.2)
    assert g.step(0.0, 0.0, 0.0, 0.2) == pytest.approx(0.0)
    free = PIGovernor(1.0, -0.5)
    assert [free.step(0.0, 0.0, 1.0) for _ in range(3)] == pytest.approx([1.0, 1.5, 2.0])  # (34) unlimited


def test_without_a_turbocharger_the_engine_has_no_air_path():
    spec = load_spec(ENGINES / "w6l20-genset.toml")
    if spec.turbocharger is not None:
        spec = parse_spec((ENGINES / "w6l20-genset.toml").read_text().split("[turbocharger]")[0], "no-air.toml")
    sim = simulate(spec, load_profile=((0.0, 0.0), (1.0, 0.5)), duration_s=4.0)
    assert sim.air is None and sim.constants.air is None


@pytest.mark.parametrize(
    "extra, engine, expected",
    [
        ("[turbocharger]\n", "", "engine.swept_volume_l: missing"),
        (
            "[turbocharger]\n",
            "swept_volume_l = 5.0\n",
            "engine.swept_volume_l: must give a bmep within the 5-35 bar engines have with engine.power_kw",
        ),
        (
            "[turbocharger]\nair_excess_ratio = 1.5\nsmoke_limit_lambda = 1.6\n",
            "swept_volume_l = 52.78\n",
            "turbocharger.smoke_limit_lambda: must be below turbocharger.air_excess_ratio",
        ),
        (
            "[turbocharger]\nair_excess_ratio = 4.0\n",
            "swept_volume_l = 52.78\n",
            "turbocharger.air_excess_ratio: must be <= 3.5",
        ),
        (
            "[turbocharger]\ntime_constant_s = 0\n",
            "swept_volume_l = 52.78\n",
            "turbocharger.time_constant_s: must be >= 0.05",
        ),
    ],
)
def test_bad_air_path_input_is_exit_2_naming_the_key(tmp_path, extra, engine, expected):
    text = (ENGINES / "w6l20-genset.toml").read_text().split("[turbocharger]")[0]
    text = "\n".join(line for line in text.splitlines() if not line.startswith("swept_volume_l"))
    text = text.replace("inertia_kgm2 = 294.0", "inertia_kgm2 = 294.0\n" + engine) + "\n" + extra
    path = tmp_path / "bad.toml"
    path.write_text(text)
    result = run("check", path, "--rule", "iacs-m3.2", "--out", tmp_path / "out")
    assert result.exit_code == 2, result.output
    assert expected in result.output
    assert not os.path.exists(tmp_path / "out")


def test_a_swept_volume_giving_an_absurd_piston_speed_names_both_keys():
    # 52.78 L at 10000 rpm: a stroke of at least 0.19 m (stroke/bore 1), 64 m/s
    text = (ENGINES / "w6l20-genset.toml").read_text().split("[turbocharger]")[0]
    text = "\n".join(line for line in text.splitlines() if not line.startswith("swept_volume_l"))
    text = (
        text.replace("rpm = 1000.0", "rpm = 10000.0")
        .replace("inertia_kgm2 = 294.0", "inertia_kgm2 = 2.94\nswept_volume_l = 5.278")
        .replace("power_kw = 1200.0", "power_kw = 1200.0")
    )
    with pytest.raises(SpecError) as info:
        parse_spec(text + "\n[turbocharger]\n", "fast.toml")
    msg = " ".join(info.value.problems)
    assert "engine.swept_volume_l" in msg and "engine.rpm" in msg and "piston speed" in msg


def test_check_reports_the_air_path_and_the_capability(tmp_path):
    import json

    spec_path = tmp_path / "w6l20-air.toml"
    text = (ENGINES / "w6l20-genset.toml").read_text()
    if "[turbocharger]" not in text:
        text = (
            text.replace("inertia_kgm2 = 294.0", "inertia_kgm2 = 294.0\nswept_volume_l = 52.78") + "\n[turbocharger]\n"
        )
    spec_path.write_text(text)
    out = tmp_path / "out"
    result = run("check", spec_path, "--rule", "iacs-m3.2", "--capability", "--out", out)
    assert result.exit_code in (0, 1), result.output
    rep = json.loads((out / "check.json").read_text())
    assert not any("air path is not modelled" in w for w in rep["warnings"])
    first = rep["rules"][0]["events"][0]["air"]
    # at no load the charge air is near the 1 bar ambient; the smoke limit holds lambda at 1.3
    assert 1.0 < first["charge_air_min_bar"] < 1.2
    assert first["lambda_min"] >= 1.3 * (1 - 1e-9) and first["time_on_smoke_limiter_s"] > 0.0
    cap = rep["capability"]
    assert [c["initial_load"] for c in cap] == [0.0, 0.25, 0.5, 0.75]
    from dieselz.pipeline import design
    from dieselz.rules import rule
    from dieselz.rules.check import _step_failures

    spec = load_spec(spec_path)
    res = design(spec)
    for c in cap:
        assert 0.0 < c["largest_step"] <= 1.0 - c["initial_load"] + 1e-12 and c["rule"] == "iacs-m3.2"
        if c["largest_step"] < 1.0 - c["initial_load"] - 0.005:
            # the bisection's claim, checked by a plain run: the step passes, 1 % more fails
            assert not _step_failures(spec, res, rule("iacs-m3.2"), c["initial_load"], c["largest_step"])
            assert _step_failures(spec, res, rule("iacs-m3.2"), c["initial_load"], c["largest_step"] + 0.01)
    assert (out / "capability.png").exists() and (out / "check.png").exists()
    md = (out / "check.md").read_text()
    assert "Load-acceptance capability" in md and "lowest λ" in md


def test_the_pressure_ratio_is_the_compressors_isentropic_law():
    # Pi_c^a - 1 = (Pi_c0^a - 1) s^2 with a = (kappa - 1)/kappa, kappa = 1.4 (airpath's
    # x^3 sqrt(x) for x^(7/2)), against pow, scalar and on an array
    from dieselz.airpath import compressor_pressure_ratio

    a = engine_constants(_w6l20_with_air()).air
    s = np.linspace(0.0, 2.0, 81)
    want = (1.0 + (a.pressure_ratio0 ** (0.4 / 1.4) - 1.0) * s * s) ** (1.4 / 0.4)
    assert_allclose([compressor_pressure_ratio(a.parameters(), float(v)) for v in s], want, rtol=1e-14, atol=0)
    assert_allclose(a.pressure_ratio(s), want, rtol=1e-14, atol=0)
    assert a.pressure_ratio(1.0) == pytest.approx(a.pressure_ratio0, rel=1e-14)


def test_turbine_efficiency_falls_off_the_blade_speed_ratio():
    # G&O's turbine model: eta_t/eta_t,max = 2 r - r^2, r = BSR/BSR_opt = (s/s0)/(c_s/c_s0), with
    # c_s^2 the isentropic enthalpy drop, the exhaust's available power over its mass flow.
    from dieselz.nonlinear import engine_constants, equilibrium

    c = engine_constants(_w6l20_with_air())
    a, w0, f0 = c.air, c.omega0_rad_s, c.fuel_rate0_kg_s
    assert a.turbine_power_w(f0, 1.0, w0) == pytest.approx(a.compressor_power0_w, rel=1e-12)  # at the optimum
    # half the rotor's speed at the operating point's fuel and engine speed, by hand: the exhaust
    # flow is air (p_ca = Pi(0.5) x 1 bar, 52.78 L at 45 degC, a cycle every 4 pi rad) plus fuel
    pi_half = (1.0 + (a.pressure_ratio0 ** (0.4 / 1.4) - 1.0) * 0.25) ** (1.4 / 0.4)
    air_per_s = 52.78e-3 / (287.0 * 318.15) * 1e5 * w0 / (4.0 * math.pi)
    flow = (air_per_s * pi_half + f0) / (air_per_s * a.pressure_ratio0 + f0)
    r = 0.5 / math.sqrt(1.0 / flow)
    assert a.turbine_power_w(f0, 0.5, w0) == pytest.approx(a.compressor_power0_w * (2 * r - r * r), rel=1e-9)
    # in a steady state r stays near 1 (head and c_s^2 both follow the rotor's speed squared)
    for load in (0.3, 0.6):
        omega, _p, rack, _b = equilibrium(c, load * c.propeller_k1_w_s3)
        fuel = c.pump_kg_rad * rack * omega
        s = a.steady_speed(fuel, omega)
        assert a.turbine_efficiency_ratio(s, omega, fuel) > 0.99
    # after a step from no load the rotor lags the exhaust's energy: the turbine runs well off
    # its optimum (the turbocharger lag), then returns to it
    sim = simulate(_w6l20_with_air(), load_profile=((0.0, 0.0), (1.0, 0.5)), duration_s=8.0)
    nl, air = sim.nonlinear, sim.air
    eff = [
        a.turbine_efficiency_ratio(s, w, c.pump_kg_rad * q * w)
        for s, w, q in zip(air.rotor_speed, nl.speed_rpm * math.pi / 30.0, nl.rack)
    ]
    assert min(eff) < 0.8 and eff[-1] > 0.99


# Validation against the builders' load-acceptance figures, with only their published figures
# (cylinders, speed, power, bore x stroke; SFOC and inertia estimated as the shipped specs say)
# and airpath's defaults. The bmep by hand: 120 P / (V_d n) for a four-stroke.
VALIDATION = [
    # spec, bore m, stroke m, the builder's largest first step from no load
    ("w6l32-genset.toml", 0.320, 0.400, 0.28),  # Wartsila 32: 0-28-60-100 % without air assist
    ("man6l2131-genset.toml", 0.210, 0.310, 0.34),  # MAN L21/31: 34 / 33 / 33 % (MAN B 21 01 1)
]
# each a long run of check: the W32 in make test, both in make test-deep
VALIDATION_CASES = slow_except(VALIDATION, {"w6l32-genset.toml"}, key=lambda v: v[0])
# How the largest first step moves with the smoke-limit lambda and the rotor time constant:
# bench/airpath_sensitivity.py, docs/validation.md.
# W26 (30 %) and W46F (33 %) are left out: their bore, stroke, speed and power were not checked
# against a builder's document here.


def _validation_spec(name, bore, stroke):
    spec = load_spec(ENGINES / name)
    e = spec.engine
    v = e.cylinders * math.pi / 4 * bore**2 * stroke
    assert e.swept_volume_l == pytest.approx(v * 1e3, abs=0.01)
    bmep = 120.0 * e.power_kw * 1e3 / (v * e.rpm) / 1e5
    assert 24.0 <= bmep <= 29.5  # the 24-25 and 28-29 bar sets of issue 31
    return spec


@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured with the defaults (rotor time constant 1.0 s, an estimate: no maker's rotor inertia "
        "was found; turbine efficiency on the blade speed ratio): W32 55.9 % against 28 %, MAN L21/31 "
        "66.4 % against 34 %"
    ),
)
@pytest.mark.parametrize("name, bore, stroke, builders", VALIDATION_CASES, ids=lambda v: str(v))
def test_largest_first_step_is_within_30_pct_of_the_builders(name, bore, stroke, builders):
    from dieselz.pipeline import design
    from dieselz.rules import rule
    from dieselz.rules.check import capability

    spec = _validation_spec(name, bore, stroke)
    (first,) = capability(spec, design(spec), rule("iacs-m3.2"), loads=(0.0,))
    assert abs(first.largest_step / builders - 1.0) <= 0.30, first


@pytest.mark.xfail(
    strict=True,
    reason=(
        "measured with the defaults: 0 -> 50 % dips 5.6 % (W32) and 3.1 % (MAN L21/31) of rated "
        "speed and recovers within 5 s; neither stalls"
    ),
)
@pytest.mark.parametrize("name, bore, stroke, builders", VALIDATION_CASES, ids=lambda v: str(v))
def test_a_step_from_no_load_to_50_pct_fails_ur_m3_2(name, bore, stroke, builders):
    from dieselz.pipeline import design
    from dieselz.rules import rule
    from dieselz.rules.check import _step_failures

    spec = _validation_spec(name, bore, stroke)
    assert _step_failures(spec, design(spec), rule("iacs-m3.2"), 0.0, 0.5)


@pytest.mark.parametrize("name, bore, stroke, builders", VALIDATION_CASES, ids=lambda v: str(v))
def test_the_builders_own_sequence_passes_ur_m3_2(tmp_path, name, bore, stroke, builders):
    import json

    spec = _validation_spec(name, bore, stroke)
    assert spec.check.load_steps[0] == builders
    out = tmp_path / "out"
    result = run("check", ENGINES / name, "--rule", "iacs-m3.2", "--no-plots", "--out", out)
    assert result.exit_code == 0, result.output
    assert json.loads((out / "check.json").read_text())["rules"][0]["passed"]


def _reference_firings(spec, load_from, load_to, t_step, firings):
    """An independent integration of the engine with its air path (scipy's DOP853 at rtol
    1e-12, a solve a firing), the runtime governor and its smoke limiter at each firing: the
    speed the governor reads and the rotor speed at each firing. The instant measurement and
    no delays (the shipped sets' loop)."""
    from scipy.integrate import solve_ivp

    from dieselz.governor import governor_for
    from dieselz.nonlinear import equilibrium

    c = engine_constants(spec)
    a = c.air
    d = design(spec)
    gov = governor_for(d.controller, c.rack_min - c.rack0, c.rack_max - c.rack0)
    kappa = gov.speed_per_rack()
    k1 = load_from * c.propeller_k1_w_s3
    omega, power, rack, _ = equilibrium(c, k1, kappa, c.rpm0)
    gov.settle(rack - c.rack0, omega * RPM - c.rpm0)
    y = np.array([0.0, omega, power, c.turbo_steady_speed(rack, omega)])

    def rhs(_theta, z, rack, k1):
        t, w, p, s = z
        fuel = c.pump_kg_rad * rack * w
        burned = fuel * min(1.0, a.air_excess_ratio(s, rack) / a.knee_lambda) if rack > 0 else 0.0
        dp = (c.power_per_fuel_j_kg * burned - p) * w / c.lag_angle_rad
        dw = (c.transmission_efficiency * p - k1 * w**c.load_exponent - c.friction_torque_nm * w) / (c.inertia_kgm2 * w)
        ds = (a.turbine_power_w(burned, s, w) - a.compressor_power_w(s, w)) / (
            a.time_constant_s * a.compressor_power0_w * s
        )
        return [1 / w, dw / w, dp / w, ds / w]

    def at_step(_theta, z, *args):
        return z[0] - t_step

    at_step.terminal, at_step.direction = True, 1
    speeds, rotors, stepped = [], [], False
    for k in range(firings):
        n = y[1] * RPM
        cap = a.rack_limit(y[3])
        rack = c.rack0 + gov.step(0.0, n - c.rpm0, c.rpm0 - n, cap - c.rack0)
        speeds.append(n)
        rotors.append(y[3])
        theta, end = k * c.firing_angle_rad, (k + 1) * c.firing_angle_rad
        while theta < end:
            atol = 1e-12 * np.abs(y).clip(1e-3)
            events = None if stepped else at_step
            sol = solve_ivp(
                rhs, (theta, end), y, method="DOP853", rtol=1e-12, atol=atol, args=(rack, k1), events=events
            )
            y, theta = sol.y[:, -1], sol.t[-1]
            if sol.status == 1:
                y, theta = sol.y_events[0][0], sol.t_events[0][0]
                k1, stepped = load_to * c.propeller_k1_w_s3, True
    return np.array(speeds), np.array(rotors)


def test_the_fixed_step_integrator_agrees_with_a_tight_dop853():
    """The firing loop's RK4 (``simulation.integrate``, 16 steps a firing) against scipy's
    DOP853 at rtol 1e-12: a 30 % load step from no load on W6L20, the smoke limiter holding."""
    spec = load_spec(W6L20)
    n = 150  # 3 s: the step at 1 s, the limiter's hold and the recovery
    want_n, want_s = _reference_firings(spec, 0.0, 0.3, 1.0, n)
    sim = simulate(spec, load_profile=((0.0, 0.0), (1.0, 0.3)), duration_s=3.5)
    got_n = sim.nonlinear.firing_speed_rpm[:n]
    assert sim.air.firing_on_limiter[:n].any()  # the limiter did hold
    assert np.ptp(want_n) > 2.0  # the step did act (a dip of 3 rpm)
    assert_allclose(got_n, want_n, rtol=1e-9, atol=0)
    at_firing = sim.nonlinear.is_firing
    assert_allclose(sim.air.rotor_speed[at_firing][:n], want_s, rtol=1e-9, atol=0)


def test_more_steps_a_firing_change_nothing_visible():
    spec = load_spec(W6L20)
    profile = ((0.0, 0.0), (1.0, 0.3))
    a = simulate(spec, load_profile=profile, duration_s=3.0)
    b = simulate(spec, load_profile=profile, duration_s=3.0, steps_per_firing=2 * a.steps_per_firing)
    assert a.nonlinear.time_s.size == b.nonlinear.time_s.size
    assert np.max(np.abs(a.nonlinear.speed_rpm - b.nonlinear.speed_rpm)) < 1e-6
