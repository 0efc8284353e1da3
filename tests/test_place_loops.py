"""Pole placement on the loops real governors have (issue "Pole placement on the loops real
governors have"): the shipped generator sets with a mean-speed measurement and computation
delays, and a property test over the whole spec space that nothing crashes.

References built here: the plant discretised independently (``_references.reference_plant``:
scipy's expm of the model with the delays as shift registers and the mean speed as the
integral of the speed), the closed loop multiplied out from the reported R and P, Ms on a
dense frequency grid, and the issue's own independent deadbeat-rest figures for wn.
"""

import dataclasses
import json
import math
import re
from pathlib import Path

import numpy as np
import pytest
from _references import reference_plant_of
from click.testing import CliRunner
from conftest import DEEP, slow_except
from hypothesis import given, note, settings
from hypothesis import strategies as st
from numpy.testing import assert_allclose

from dieselz.cli import main
from dieselz.errors import DesignError
from dieselz.pipeline import design
from dieselz.spec import load_spec, parse_spec

ROOT = Path(__file__).resolve().parents[1]
GENSETS = ("w6l20-genset", "cat3516-genset", "man6l2131-genset")
LOOPS = {"mean + 0": ("mean", 0), "instant + 1": ("instant", 1), "mean + 1": ("mean", 1), "mean + 2": ("mean", 2)}

# The issue's independent construction (an RST placement with every pole beyond the pair at the
# origin, on its own discretised plant, friction included): the largest wn with Ms <= 1.6. Ours
# keeps the stable plant poles (cancelled) instead of moving them to the origin, so it is held
# to within 10 % of these.
ISSUE_WN = {
    ("w6l20-genset", "mean + 0"): 17.8,
    ("w6l20-genset", "instant + 1"): 11.7,
    ("w6l20-genset", "mean + 1"): 9.5,
    ("w6l20-genset", "mean + 2"): 6.3,
    ("cat3516-genset", "mean + 0"): 48.8,
    ("cat3516-genset", "instant + 1"): 37.8,
    ("cat3516-genset", "mean + 1"): 33.2,
    ("cat3516-genset", "mean + 2"): 25.7,
}


def _dense_ms(d):
    n = int(d.plant.order[0])
    c = d.controller
    z = np.exp(1j * np.linspace(1e-7, np.pi, 200_001))
    L = (
        np.polyval(c.r[0], z)
        * np.polyval(d.plant.b[0, :n], z)
        / (np.polyval(c.p[0], z) * np.polyval(d.plant.a[0, : n + 1], z))
    )
    return float(np.max(np.abs(1.0 / (1.0 + L))))


@pytest.mark.parametrize("loop", LOOPS)
@pytest.mark.parametrize("name", slow_except(GENSETS, {"w6l20-genset"}))
def test_every_shipped_genset_designs_on_the_real_loops(name, loop, tmp_path):
    measurement, delay = LOOPS[loop]
    path = ROOT / "engines" / f"{name}.toml"
    res = CliRunner().invoke(
        main,
        [
            "design",
            str(path),
            "--measurement",
            measurement,
            "--computation-delay",
            str(delay),
            "--json",
            "--no-plots",
            "--out",
            str(tmp_path),
        ],
    )
    assert res.exit_code == 0, res.output
    rep = json.loads(res.stdout)
    assert (tmp_path / "report.md").read_text().count("## Closed loop") == 1
    d = design(load_spec(path).with_overrides(speed_measurement=measurement, computation_delay=delay))
    c = d.controller
    n = int(d.plant.order[0])
    # P A + R B on the independently discretised plant is the polynomial of the placed poles
    num, den = reference_plant_of(d, measurement == "mean", delay)
    ref = np.polyadd(np.convolve(c.p[0], den), np.convolve(c.r[0], num))
    extra = ref.size - (2 * n + 1)
    assert np.all(np.abs(ref[ref.size - extra :]) < 1e-12)
    assert_allclose(ref[: ref.size - extra], np.real(np.poly(c.target_poles[0])), rtol=1e-9, atol=1e-9)
    # integral action, stability, Ms on a dense grid
    assert abs(np.polyval(c.s[0], 1.0)) < 1e-12
    assert np.all(np.abs(np.roots(ref[: ref.size - extra])) < 1.0)
    ms = _dense_ms(d)
    assert ms <= 1.6 * (1 + 1e-9)
    assert_allclose(rep["margins"]["sensitivity_peak"], ms, rtol=1e-6)
    if (name, loop) in ISSUE_WN:
        assert float(c.natural_frequency_rad_s[0]) >= 0.9 * ISSUE_WN[name, loop]


def test_the_man_set_with_mean_speed_runs_through_design_simulate_and_check(tmp_path):
    """The crash the issue reports (exit 3 in report.md's paper comparison) and what follows."""
    text = (ROOT / "engines" / "man6l2131-genset.toml").read_text()
    assert "[governor]" in text and "speed_measurement" not in text
    spec = tmp_path / "man-mean.toml"
    spec.write_text(text.replace("[governor]", '[governor]\nspeed_measurement = "mean"'))
    path = str(spec)
    runner = CliRunner()
    res = runner.invoke(main, ["design", path, "--out", str(tmp_path / "d")])
    assert res.exit_code == 0, res.output
    md = (tmp_path / "d" / "report.md").read_text()
    assert "Not applicable: the paper's method has no design on this engine's ideal loop" in md
    rep = json.loads((tmp_path / "d" / "report.json").read_text())
    assert rep["paper_design_on_loop"]["applicable"] is False
    assert "not applicable" in res.stdout
    res = runner.invoke(main, ["simulate", path, "--load-step", "0.1", "--no-plots", "--out", str(tmp_path / "s")])
    assert res.exit_code == 0, res.output
    res = runner.invoke(main, ["check", path, "--rule", "iacs-m3.2", "--no-plots", "--out", str(tmp_path / "c")])
    assert res.exit_code in (0, 1), res.output  # a verdict, either way
    assert (tmp_path / "c" / "check.json").exists()


def test_a_near_common_factor_at_the_delays_poles_is_designed():
    """The issue's random spec: a four-stroke genset with the mean speed, a firing of delay and
    9 deg of injection delay has a plant zero beside the delays' poles at 0 (refused as
    "Sylvester matrix singular" before). It designs, and the closed loop is the placed one."""
    s = load_spec(ROOT / "engines" / "w6l20-genset.toml")
    import dataclasses

    s = dataclasses.replace(s, model=dataclasses.replace(s.model, injection_delay_deg=9.0))
    d = design(s.with_overrides(speed_measurement="mean", computation_delay=1))
    zeros = np.asarray(d.plant.zeros[0])
    assert np.min(np.abs(zeros[np.isfinite(zeros)])) < 1e-2  # a zero near the poles at 0
    c = d.controller
    n = int(d.plant.order[0])
    cl = np.polyadd(np.convolve(c.p[0], d.plant.a[0, : n + 1]), np.convolve(c.r[0], d.plant.b[0, :n]))
    assert_allclose(cl, np.real(np.poly(c.target_poles[0])), atol=1e-12)
    assert _dense_ms(d) <= 1.6 * (1 + 1e-9)


# ------------------------------------------------------------------ the whole spec space


def _log_uniform(lo, hi):
    return st.floats(math.log(lo), math.log(hi)).map(math.exp)


@st.composite
def specs(draw, genset=None):
    """A random physical spec, as TOML text, and what it is (genset, method, loop)."""
    is_genset = draw(st.booleans()) if genset is None else genset
    stroke = 4 if is_genset else draw(st.sampled_from([2, 4]))
    cylinders = draw(st.integers(3, 20) if is_genset else st.integers(1, 14))
    rpm = draw(_log_uniform(60.0, 250.0) if stroke == 2 else _log_uniform(400.0, 1800.0))
    power_kw = draw(_log_uniform(100.0, 60000.0) if stroke == 2 else _log_uniform(50.0, 20000.0))
    sfoc = draw(st.floats(165.0, 230.0))  # g/kWh
    h_s = draw(st.floats(0.3, 5.0))  # inertia constant J w^2 / (2 P)
    omega = rpm * 2 * math.pi / 60
    load_exponent = 0.0 if is_genset else draw(st.sampled_from([0.0, 1.0, 2.0, 3.0, 4.0]))
    method = "place" if is_genset else draw(st.sampled_from(["cancel", "place"]))
    measurement = draw(st.sampled_from(["instant", "mean"]))
    delay = draw(st.integers(0, 2))
    lines = [
        "[engine]",
        'name = "random engine"',
        f"cylinders = {cylinders}",
        f"stroke = {stroke}",
        f"rpm = {rpm!r}",
        f"power_kw = {power_kw!r}",
        f"fuel_rate_kg_s = {sfoc * power_kw / 3.6e6!r}",
        f"rack = {draw(st.floats(0.5, 0.95))!r}",
        f"inertia_kgm2 = {2 * h_s * power_kw * 1e3 / omega**2!r}",
        "[model]",
        f"transmission_efficiency = {draw(st.floats(0.9, 1.0))!r}",
        f"pressure_buildup_deg = {draw(st.floats(30.0, 120.0))!r}",
        f"injection_delay_deg = {draw(st.sampled_from([0.0, draw(st.floats(0.0, 30.0))]))!r}",
        f"load_exponent = {load_exponent!r}",
        f"friction_power_pct = {draw(st.floats(5.0, 15.0)) if is_genset else draw(st.sampled_from([0.0, 8.0]))!r}",
        "[governor]",
        f'speed_measurement = "{measurement}"',
        f"computation_delay = {delay}",
    ]
    if method == "place":
        lines.append(f"droop_pct = {draw(st.sampled_from([0.0, draw(st.floats(0.5, 6.0))]))!r}")
    zeta = draw(st.floats(0.5, 0.9))
    lines += ["[design]", f"damping_ratio = {zeta!r}", f'method = "{method}"']
    auto = True
    if method == "place":
        if draw(st.booleans()):
            lines.append(f"max_sensitivity = {draw(st.floats(1.3, 2.5))!r}")
        if draw(st.integers(0, 3)) == 0:
            auto = False
            lines.append(f"natural_frequency_rad_s = {draw(_log_uniform(0.5, 50.0))!r}")
        lines.append(f'rest_poles = "{draw(st.sampled_from(["deadbeat", "deadbeat", "auxiliary"]))}"')
    text = "\n".join(lines) + "\n"
    return text, dict(
        genset=is_genset,
        method=method,
        measurement=measurement,
        delay=delay,
        auto=auto,
        default_rest="auxiliary" not in text,
        default_ms="max_sensitivity" not in text,
        zeta=zeta,
        h_over_t=h_s / (4.0 * math.pi / (cylinders * omega)),  # H / the firing interval (4-stroke gensets)
    )


def _run(args):
    res = CliRunner().invoke(main, args)
    assert res.exit_code != 3 and "Traceback" not in res.output, res.output
    assert not isinstance(res.exception, Exception) or isinstance(res.exception, SystemExit), repr(res.exception)
    if res.exit_code == 2:
        # a message that names a key, an option or the reason
        assert "dieselz: error:" in res.stderr and any(
            word in res.stderr for word in (".", "--", "no design", "must")
        ), res.stderr
    return res


def _must_design(kind):
    """The issue's promise: place designs every genset with a mean measurement and up to two
    firings of delay under the default Ms bound (wn automatic, the default rule), at the
    damping ratios where the bound can be met: zeta >= 0.6. Below, a pair that lightly damped
    can itself need more: a deep run found a 3-cylinder set at zeta = 0.5 whose least Ms over
    every wn is 1.651 (it designs at 0.55); there the refusal states that least Ms. And where
    the inertia constant H is at least 12 firing intervals: the load law makes the shaft
    unstable at 1/(2 H), and with two firings of delay at zeta = 0.6 the bound is met from
    H/T = 10.9 only (docs/method.md; a deep run found a set at H/T = 5.0, zeta = 0.75, mean
    speed and one firing, whose least Ms is 1.646: ``test_a_short_inertia_against_the_firing_interval_is_refused_with_its_least_ms``)."""
    return (
        kind["genset"]
        and kind["h_over_t"] >= 12.0
        and kind["zeta"] >= 0.6
        and kind["measurement"] == "mean"
        and kind["auto"]
        and kind["default_ms"]
        and kind["default_rest"]
    )


# the deep run's counterexample to "every genset designs" (ζ 0.75, mean speed, one firing)
SHORT_H = """[engine]
name = "short inertia"
cylinders = 3
stroke = 4
rpm = 403.4287934927351
power_kw = 54.598150033144236
fuel_rate_kg_s = 0.0025024152098524445
rack = 0.5
inertia_kgm2 = {inertia!r}
[model]
transmission_efficiency = 1.0
pressure_buildup_deg = 30.0
injection_delay_deg = 0.0
load_exponent = 0.0
friction_power_pct = 5.0
[governor]
speed_measurement = "mean"
computation_delay = {delay}
droop_pct = 0.0
[design]
damping_ratio = {zeta}
method = "place"
"""


def _short_h(h_over_t, zeta, delay):
    omega = 403.4287934927351 * math.pi / 30.0
    t = 4.0 * math.pi / (3 * omega)
    inertia = 2.0 * h_over_t * t * 54.598150033144236e3 / omega**2
    return parse_spec(SHORT_H.format(inertia=inertia, zeta=zeta, delay=delay), "short inertia")


@pytest.mark.parametrize(
    "h_over_t, zeta, delay, designs",
    [(5.0, 0.75, 1, False), (5.8, 0.75, 1, True), (10.3, 0.6, 2, False), (11.5, 0.6, 2, True)],
)
def test_a_short_inertia_against_the_firing_interval_is_refused_with_its_least_ms(h_over_t, zeta, delay, designs):
    """The limit docs/method.md tabulates: the constant-power set's shaft is unstable at
    1/(2H), so below some H/T no wn meets Ms <= 1.6; there the refusal states the least Ms,
    and a design at that Ms bound exists (an independent design with it given)."""
    spec = _short_h(h_over_t, zeta, delay)
    if designs:
        assert str(design(spec).controller.status[0]) == "ok"
        return
    with pytest.raises(DesignError) as err:
        design(spec)
    stated = re.search(r"the least Ms over wn up to the Nyquist frequency is ([0-9.]+)", str(err.value))
    assert stated, str(err.value)
    least = float(stated.group(1))
    assert least > 1.6
    relaxed = dataclasses.replace(spec, design=dataclasses.replace(spec.design, max_sensitivity=least * 1.001))
    assert str(design(relaxed).controller.status[0]) == "ok"


@settings(max_examples=2000 if DEEP else 10)
@given(specs())
def test_design_sweep_and_simulate_never_crash(tmp_path_factory, example):
    text, kind = example
    note(text)
    tmp = tmp_path_factory.mktemp("spec")
    path = tmp / "engine.toml"
    path.write_text(text)
    res = _run(["design", str(path), "--json", "--no-plots", "--out", str(tmp / "d")])
    if _must_design(kind):
        assert res.exit_code == 0, res.output
    if res.exit_code == 0:
        json.loads(res.stdout)
        assert (tmp / "d" / "report.md").read_text().strip()
    _run(["sweep", str(path), "--damping", "0.6,0.8", "--format", "csv"])
    _run(["simulate", str(path), "--load-step", "0.05", "--duration", "2", "--no-plots", "--out", str(tmp / "s")])


@settings(max_examples=300 if DEEP else 3)
@given(specs(genset=True))
def test_check_of_a_random_genset_never_crashes(tmp_path_factory, example):
    text, kind = example
    note(text)
    tmp = tmp_path_factory.mktemp("spec")
    path = tmp / "engine.toml"
    path.write_text(text)
    res = _run(["check", str(path), "--rule", "iso8528-5:G2", "--no-plots", "--out", str(tmp / "c")])
    if _must_design(kind):
        assert res.exit_code in (0, 1), res.output
