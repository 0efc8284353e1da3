"""``dieselz check``: the governed nonlinear engine against class rules and ISO 8528-5.

Each rule prescribes a load sequence (``profile``); it is run on the nonlinear engine of
``dieselz.simulation`` with the governor designed at the spec's operating point, starting in
the steady state of its first load. The sequence's steps (``simulation.load_events``, with the
rule's recovery band) give every criterion's measured value:

- ``peak_deviation_pct``: the largest |n - n_before| over the rule's events, % of rated speed;
- ``recovery_time_s``: the longest time to re-enter the band about the final steady speed for
  good (0 where the speed never left it; inf where it did not return within the hold);
- ``peak_speed_pct``: the highest speed over the events, % of rated;
- ``permanent_speed_variation_pct``: the largest |n_final - n_rated| over the loads, % of rated;
- ``steady_band_pct``: the largest peak-to-peak speed over the last part of each hold, %;
- ``droop_pct``: the steady speed at no load minus at rated load (``nonlinear.equilibrium``), %.

The rated speed is the spec's engine.rpm (its operating point is taken as the rating).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..errors import SpecError
from ..jsonvalues import finite_or_none
from ..spec import MAX_TRIP_GENERATOR_PCT, MAX_TRIP_MAIN_PCT, is_main_engine
from . import Rule, load_rules, rule

__all__ = [
    "CriterionResult",
    "RuleResult",
    "CheckResult",
    "CapabilityResult",
    "capability",
    "air_of_event",
    "profile_of",
    "run_check",
    "overspeed_trip_pct",
    "check_report",
    "check_markdown",
]

START_S = 1.0  # the first step of every sequence comes at t = 1 s, from a steady state
# the overspeed trip where the spec gives none. A main engine: 109 %, the overspeed setpoint of
# MAN B&W's two-stroke project guides (109 % of the speed at the reference point), a default for
# every main engine and not its builder's figure (UR M3.1.2 asks only for a separate overspeed
# device set at most 120 %); a generator set: 115 %, the most UR M3.2.2 allows its device
DEFAULT_TRIP_MAIN_PCT = 109.0
DEFAULT_TRIP_GENERATOR_PCT = 115.0


def overspeed_trip_pct(spec) -> tuple[float, str]:
    """(trip % of rated, where it comes from); a spec's setting above the rule's maximum is
    judged at that maximum."""
    cap = MAX_TRIP_MAIN_PCT if is_main_engine(spec) else MAX_TRIP_GENERATOR_PCT
    clause = "UR M3.1.2" if is_main_engine(spec) else "UR M3.2.2"
    if spec.check.overspeed_trip_pct is not None:
        if spec.check.overspeed_trip_pct > cap:
            return cap, (
                f"check.overspeed_trip_pct {spec.check.overspeed_trip_pct:g} % is above the {cap:g} % "
                f"{clause} allows: judged at {cap:g} %"
            )
        return spec.check.overspeed_trip_pct, "check.overspeed_trip_pct"
    if is_main_engine(spec):
        return DEFAULT_TRIP_MAIN_PCT, (
            f"default: {DEFAULT_TRIP_MAIN_PCT:g} %, not this engine builder's trip, which check.overspeed_trip_pct "
            f"sets; UR M3.1.2 allows at most {MAX_TRIP_MAIN_PCT:g} %"
        )
    return DEFAULT_TRIP_GENERATOR_PCT, "default: 115 %, the most UR M3.2.2 allows"


def load_step_caveat(spec) -> str:
    """The figures' short form of ``run_check``'s warning on the air path: how optimistic the
    spec's load steps are."""
    if spec.turbocharger is not None:
        return "air path modelled, not yet validated: load steps optimistic"
    if spec.limiter is not None:
        return f"no air path, a boost lag of {spec.limiter.boost_time_constant_s:g} s: load steps optimistic"
    return "air path not modelled: load steps optimistic"


def profile_of(r: Rule, spec) -> tuple:
    """The load sequence ((time s, load fraction), ...) ``r`` prescribes for ``spec``."""
    hold = r.hold_s
    if r.profile == "load_loss":
        return ((0.0, 1.0), (START_S, 0.0))
    steps = [(0.0, 0.0)]
    t, load = START_S, 0.0
    for s in spec.check.load_steps:
        load += s
        steps.append((t, min(load, 1.0) if abs(load - 1.0) < 1e-9 else load))
        t += hold
    steps.append((t, 0.0))  # the full rated load thrown off
    return tuple(steps)


@dataclass(frozen=True)
class CriterionResult:
    name: str
    quantity: str
    limit: float
    measured: float
    unit: str
    passed: bool
    margin: float  # limit - measured (how much is left), in ``unit``
    against: str
    clause: str
    event_time_s: float  # the step where the measured value (the worst) occurred
    note: str = ""
    events: str = "all"  # the steps it is measured on: acceptance, rejection or all

    def applies_to(self, event) -> bool:
        return event in _selected([event], self.events)


@dataclass(frozen=True)
class RuleResult:
    rule: Rule
    profile: tuple
    events: tuple  # simulation.LoadEvent, with this rule's recovery band
    criteria: tuple
    simulation: object

    @property
    def passed(self) -> bool:
        return all(c.passed for c in self.criteria)


@dataclass(frozen=True)
class CheckResult:
    spec: object
    design: object
    rules: tuple
    warnings: tuple
    capability: tuple = ()  # CapabilityResult per rule and initial load (``--capability``)

    @property
    def passed(self) -> bool:
        return all(r.passed for r in self.rules)


@dataclass(frozen=True)
class CapabilityResult:
    """The largest load step from ``initial_load`` within every load-acceptance criterion of a
    rule (fractions of rated), and the criterion that fails just beyond it."""

    rule: str
    initial_load: float
    largest_step: float
    limiting_criterion: str


CAPABILITY_LOADS = (0.0, 0.25, 0.5, 0.75)
CAPABILITY_TOLERANCE = 0.005  # the bisection's resolution, a fraction of rated load


def _step_failures(spec, result, r, initial, step):
    """The names of the rule's load-acceptance criteria a step ``initial`` -> ``initial + step``
    fails (from the steady state of ``initial``, held the rule's hold)."""
    from ..simulation import load_events, simulate

    prof = ((0.0, initial), (START_S, initial + step))
    sim = simulate(spec, result, load_profile=prof, duration_s=START_S + r.hold_s)
    events = load_events(sim, r.recovery_band_pct, r.recovery_band_of)
    return [
        k.name
        for k in _evaluate(r, events, sim, spec)
        if k.events != "rejection" and k.quantity != "droop_pct" and not k.passed
    ]


def capability(spec, result, r, loads=CAPABILITY_LOADS, tol=CAPABILITY_TOLERANCE) -> tuple:
    """The largest step from each initial load of ``loads`` that passes every load-acceptance
    criterion of ``r``, by bisection to ``tol`` (the step that passes is reported); NaN where
    the set has no steady state at that initial load, the criterion saying why."""
    out = []
    for load in loads:
        top = 1.0 - load
        try:
            failed = _step_failures(spec, result, r, load, top)
        except SpecError as exc:  # no steady state at this initial load to step from
            why = exc.problems[0].removeprefix("load_profile: ")
            out.append(CapabilityResult(r.name, load, math.nan, f"none: no steady state to start from ({why})"))
            continue
        if not failed:
            out.append(CapabilityResult(r.name, load, top, "none: the whole remaining load"))
            continue
        lo, hi = 0.0, top
        while hi - lo > tol:
            mid = 0.5 * (lo + hi)
            now = _step_failures(spec, result, r, load, mid)
            if now:
                hi, failed = mid, now
            else:
                lo = mid
        out.append(CapabilityResult(r.name, load, lo, failed[0]))
    return tuple(out)


def capability_markdown(res) -> list:
    if not res.capability:
        return []
    lines = [
        "## Load-acceptance capability",
        "",
        f"The largest load step within every load-acceptance criterion of the rule, from the steady state of "
        f"each initial load, by bisection on the nonlinear engine to {100 * CAPABILITY_TOLERANCE:g} % of rated. "
        f"The verdict above is on the spec's own check.load_steps.",
        "",
        "| rule | initial load | largest step | limited by |",
        "|---|---|---|---|",
    ]
    for c in res.capability:
        lines.append(
            f"| {c.rule} | {100 * c.initial_load:g} % | "
            f"{'—' if math.isnan(c.largest_step) else f'{100 * c.largest_step:.1f} %'} | {c.limiting_criterion} |"
        )
    return lines + [""]


def _selected(events, which):
    if which == "acceptance":
        return [e for e in events if e.load_after > e.load_before]
    if which == "rejection":
        return [e for e in events if e.load_after < e.load_before]
    return list(events)


def _measure(crit, events, sim, spec, rated):
    """(measured, step time, note, complete) of one criterion over the steps it is measured
    on; ``complete`` False where the engine stalled before one of them (a failure whatever the
    figure of the steps it reached)."""
    from ..simulation import STALL_FRACTION

    sel = _selected(events, crit.events)
    if not sel:
        return math.nan, math.nan, "no such step in the sequence", False
    reached = [e for e in sel if e.reached]
    notes = []
    missed = len(sel) - len(reached)
    if missed:
        notes.append(f"{missed} step(s) not reached: the engine stalled at t = {sim.stalled_at_s:.3g} s")
    if crit.quantity == "peak_deviation_pct" and any(
        e.end_speed_rpm <= STALL_FRACTION * rated * (1 + 1e-9) for e in reached
    ):
        notes.append(
            f"the speed fell to the stall cut-off ({100 * STALL_FRACTION:g} % of rated): the figure is a lower bound"
        )
    q = crit.quantity
    if q == "droop_pct":
        from ..simulation import equilibrium

        c = sim.constants
        n0 = equilibrium(c, 0.0, sim.speed_per_rack, sim.setpoint_rpm)[0]
        n1 = equilibrium(c, c.propeller_k1_w_s3, sim.speed_per_rack, sim.setpoint_rpm)[0]
        return float((n0 - n1) * 60.0 / (2.0 * math.pi) / rated * 100.0), math.nan, "", True
    if not reached:
        return math.nan, sel[0].time_s, "; ".join(notes), False
    if q == "peak_deviation_pct":
        vals = [abs(e.peak_deviation_rpm) / rated * 100.0 for e in reached]
    elif q == "recovery_time_s":
        vals = [e.recovery_time_s for e in reached]
        if not any(e.left_band for e in reached):
            notes.append("never left the band")
        elif any(math.isinf(v) for v in vals):
            notes.append("not back in the band within the hold")
    elif q == "peak_speed_pct":
        vals = [e.max_speed_rpm / rated * 100.0 for e in reached]
    elif q == "permanent_speed_variation_pct":
        vals = [abs(e.final_speed_rpm - rated) / rated * 100.0 for e in reached] + [
            abs(reached[0].final_speed_before_rpm - rated) / rated * 100.0
        ]
    elif q == "steady_band_pct":
        vals = [e.steady_band_rpm / rated * 100.0 for e in reached]
    else:  # pragma: no cover - the loader refuses unknown quantities
        raise ValueError(q)
    vals = [v if not math.isnan(v) else math.inf for v in vals]
    i = int(np.argmax(vals))
    return float(vals[i]), (reached[i].time_s if i < len(reached) else math.nan), "; ".join(notes), not missed


def _evaluate(r: Rule, events, sim, spec):
    rated = spec.engine.rpm
    trip, trip_from = overspeed_trip_pct(spec)
    out = []
    for crit in r.criteria:
        limit = trip if crit.limit == "overspeed_trip" else float(crit.limit)
        measured, at, note, complete = _measure(crit, events, sim, spec, rated)
        passed = complete and (bool(measured <= limit) if not math.isnan(measured) else False)
        if crit.limit == "overspeed_trip":
            note = (note + "; " if note else "") + f"trip {trip:g} % ({trip_from})"
        if not passed and complete and crit.unless == "below_overspeed_trip" and not math.isnan(measured):
            peak = max(e.max_speed_rpm for e in _selected(events, crit.events)) / rated * 100.0
            if peak < trip:
                passed = True
                note = (note + "; " if note else "") + (
                    f"above {limit:g} % but the peak {peak:.4g} % stays below "
                    f"the overspeed trip {trip:g} %, which the rule accepts"
                )
        out.append(
            CriterionResult(
                name=crit.name,
                quantity=crit.quantity,
                limit=limit,
                measured=measured,
                unit=crit.unit,
                passed=passed,
                margin=limit - measured,
                against=crit.against,
                clause=crit.clause,
                event_time_s=at,
                note=note,
                events=crit.events,
            )
        )
    return tuple(out)


def sequence_options(r, prof) -> dict:
    """``simulate``'s options for rule ``r``'s load sequence ``prof`` (``profile_of``): the
    profile, held the rule's hold after its last step."""
    return {"load_profile": prof, "duration_s": prof[-1][0] + r.hold_s}


def _sequence_error(r, prof, exc):
    """The error a rule's sequence raised, a SpecError's problems naming the sequence: the
    run's length and its loads are its steps and holds, not parameters of check."""
    if not isinstance(exc, SpecError):
        return exc
    what = f"the sequence of {len(prof) - 1} steps held {r.hold_s:g} s each (check.load_steps)"
    return SpecError(
        [f"rule {r.name}: " + p.replace("duration_s", what).replace("load_profile: ", "") for p in exc.problems],
        exc.source,
    )


def run_check(spec, rule_names, with_capability=False, design=None, runs=None) -> CheckResult:
    """Run every rule of ``rule_names`` on ``spec`` (SpecError for an unknown rule or one that
    does not apply; DesignError where the spec has no design). ``design``: the governor to run
    (a ``Design`` of this spec's loop, e.g. ``fixed.held_design``) in place of the one
    designed at the spec's point. ``runs``: the simulations of some sequences already made
    (``profile_of`` of a rule -> its Simulation, or the error that refused it), e.g. by
    ``simulation.simulate_batch`` for many specs at once."""
    from ..pipeline import design as design_at_point
    from ..simulation import load_events, simulate_batch

    if not rule_names:
        raise SpecError([f"rule_names: give at least one rule of {', '.join(load_rules())}"])
    rules = [rule(n) for n in dict.fromkeys(rule_names)]
    kind = "main" if is_main_engine(spec) else "generator"
    for r in rules:
        if r.applies_to != kind:
            what = (
                "a main engine on the propeller law (model.load_exponent = 3)"
                if r.applies_to == "main"
                else "a generator set (a load law other than the propeller's)"
            )
            raise SpecError(
                [
                    f"rule {r.name}: applies to {what}; {spec.source or spec.engine.name} is "
                    f"{'a main engine' if kind == 'main' else 'a generator set'}"
                ]
            )
    if spec.design.period_s is not None:
        raise SpecError(
            [
                "design.period_s: check runs the governor once per firing, as simulate does; design "
                "at the firing interval"
            ],
            spec.source,
        )
    held = design is not None
    result = design_at_point(spec) if not held else design
    warnings = []
    if held:
        warnings.append(
            "The governor is held (given), not designed at this spec's operating point: its margins are "
            "the held governor's on this spec's loop."
        )
    if spec.turbocharger is None:
        warnings.append(
            "The air path is not modelled ([turbocharger] absent): the engine takes any rack at once, "
            "whatever its charge air, so load steps are optimistic."
            + ("" if spec.limiter is None else " [limiter] caps the rack by a boost lag without physics.")
        )
    else:
        # measured with the defaults on the W32 and MAN L21/31 sets: first steps of 56 % and 66 %
        # where their builders state 28 % and 34 % (tests/test_airpath.py, the validation xfails)
        warnings.append(
            "The air path is a first mean-value model, not yet validated: with its default "
            "turbocharger time constant (an estimate) it lets a medium-speed set take about twice "
            "the first load step its builder states, so load steps are still optimistic."
        )
    if spec.model.friction_power_pct == 0.0:
        warnings.append(
            "No mechanical losses modelled (model.friction_power_pct = 0): at no load the rack is 0 "
            "and an unloaded engine has no steady state below a peak."
        )
    runs = dict(runs or {})
    results = []
    for r in rules:
        prof = profile_of(r, spec)
        if prof not in runs:
            runs[prof] = simulate_batch([(spec, result, sequence_options(r, prof))])[0]
        if isinstance(runs[prof], Exception):
            raise _sequence_error(r, prof, runs[prof]) from None
        sim = runs[prof]
        events = load_events(sim, r.recovery_band_pct, r.recovery_band_of)
        results.append(
            RuleResult(rule=r, profile=prof, events=events, criteria=_evaluate(r, events, sim, spec), simulation=sim)
        )
    if any(not np.isnan(r.simulation.stalled_at_s) for r in results):
        warnings.append("The engine stalled (its speed fell below 30 % of rated) during a sequence.")
    cap = ()
    if with_capability:
        for r in rules:
            if r.profile == "load_loss":
                raise SpecError(
                    [f"with_capability: {r.name} has no load acceptance (its sequence throws the load off)"]
                )
            cap += capability(spec, result, r)
    return CheckResult(spec=spec, design=result, rules=tuple(results), warnings=tuple(warnings), capability=cap)


def air_of_event(sim, e) -> dict | None:
    """The air path over a step's window: the lowest charge air (bar absolute) and lambda, the
    time on the smoke limiter, the turbocharger's lowest and highest speed (% of its speed at
    the operating point). None without an air path or for a step not reached."""
    a = sim.air
    if a is None or not e.reached:
        return None
    t = sim.nonlinear.time_s
    sel = (t >= e.time_s) & (t <= e.window_end_s)
    lam = a.air_excess_ratio[sel]
    return {
        "charge_air_min_bar": float(np.min(a.charge_air_bar[sel])),
        "lambda_min": float(np.nanmin(lam)) if np.any(lam == lam) else None,
        "time_on_smoke_limiter_s": a.time_on_limiter_s(sim.nonlinear.firing_time_s, e.time_s, e.window_end_s),
        "turbo_speed_min_pct": 100.0 * float(np.min(a.rotor_speed[sel])),
        "turbo_speed_max_pct": 100.0 * float(np.max(a.rotor_speed[sel])),
    }


def check_report(res: CheckResult, files=()) -> dict:
    """check.json: ``passed``, the governor and the loop, and per rule its criteria and events."""
    from .._version import __version__

    s, d = res.spec, res.design
    c = d.controller
    row = lambda a: [float(v) for v in np.asarray(a).reshape(-1, np.shape(a)[-1])[0]]  # noqa: E731
    return {
        "passed": res.passed,
        "dieselz_version": __version__,
        "engine": s.engine.name,
        "spec": s.source,
        "rated_speed_rpm": s.engine.rpm,
        "warnings": list(res.warnings),
        "governor": {
            "method": s.design.method,
            "r": row(c.r),
            "p": row(c.p),
            "t": row(c.t if c.t is not None else c.r),
            "damping_ratio": s.design.damping_ratio,
            "period_s": float(d.period_s[0]),
            "droop_pct": s.governor.droop_pct,
            "gain_margin_db": finite_or_none(d.margins.gain_margin_db[0]),
            "phase_margin_deg": finite_or_none(d.margins.phase_margin_deg[0]),
            "sensitivity_peak": finite_or_none(d.margins.sensitivity_peak[0]),
        },
        "model": {
            "speed_measurement": s.governor.speed_measurement,
            "computation_delay": s.governor.computation_delay,
            "injection_delay_deg": s.model.injection_delay_deg,
            "load_exponent": s.model.load_exponent,
            "friction_power_pct": s.model.friction_power_pct,
        },
        "air_limiter": None if s.limiter is None else dict(vars(s.limiter)),
        "turbocharger": None if s.turbocharger is None else dict(vars(s.turbocharger)),
        **({} if s.actuator is None else {"actuator": dict(vars(s.actuator))}),
        "overspeed_trip_pct": overspeed_trip_pct(s)[0],
        "rules": [
            {
                "name": r.rule.name,
                "title": r.rule.title,
                "source": r.rule.source,
                "passed": r.passed,
                "notes": list(r.rule.notes),
                "recovery_band": {"pct": r.rule.recovery_band_pct, "of": r.rule.recovery_band_of},
                "profile": [{"time_s": t, "load": v} for t, v in r.profile],
                "events": [
                    {
                        "time_s": e.time_s,
                        "load_before": e.load_before,
                        "load_after": e.load_after,
                        "reached": e.reached,
                        "speed_before_rpm": finite_or_none(e.speed_before_rpm),
                        "peak_speed_rpm": finite_or_none(e.peak_speed_rpm),
                        "peak_deviation_rpm": finite_or_none(e.peak_deviation_rpm),
                        "peak_deviation_pct": finite_or_none(e.peak_deviation_rpm / s.engine.rpm * 100.0),
                        "final_speed_rpm": finite_or_none(e.final_speed_rpm),
                        "permanent_change_rpm": finite_or_none(e.permanent_change_rpm),
                        "band_rpm": finite_or_none(e.band_rpm),
                        "recovery_time_s": finite_or_none(e.recovery_time_s) if e.reached and e.left_band else None,
                        "recovery": (
                            "not reached (the engine had stalled)"
                            if not e.reached
                            else "never left the band"
                            if not e.left_band
                            else "not back within the hold"
                            if math.isinf(e.recovery_time_s)
                            else "recovered"
                        ),
                        "rack_high_reached": finite_or_none(e.rack_high_reached),
                        "rack_low_reached": finite_or_none(e.rack_low_reached),
                        "time_at_rack_limit_s": finite_or_none(e.time_at_rack_limit_s),
                        "air": air_of_event(r.simulation, e),
                    }
                    for e in r.events
                ],
                "criteria": [
                    {
                        "name": k.name,
                        "limit": k.limit,
                        "measured": finite_or_none(k.measured),
                        "unit": k.unit,
                        "passed": k.passed,
                        "margin": finite_or_none(k.margin),
                        "against": k.against,
                        "clause": k.clause,
                        "at_step_time_s": finite_or_none(k.event_time_s),
                        "note": k.note,
                    }
                    for k in r.criteria
                ],
            }
            for r in res.rules
        ],
        "capability": [
            {
                "rule": k.rule,
                "initial_load": k.initial_load,
                "largest_step": k.largest_step,
                "limiting_criterion": k.limiting_criterion,
            }
            for k in res.capability
        ],
        "files": list(files),
    }


def _fmt(x, digits=4):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float) and math.isinf(x):
        return "∞"
    return f"{x:.{digits}g}"


def check_markdown(res: CheckResult) -> str:
    """check.md: the warnings first, then each rule's criteria with limit, measured, margin, verdict."""
    s, d = res.spec, res.design
    lines = [f"# {s.engine.name}: class rules and ISO 8528-5 — {'PASS' if res.passed else 'FAIL'}", ""]
    for w in res.warnings:
        lines.append(f"> **{w}**")
    if res.warnings:
        lines.append("")
    c = d.controller
    lines += [
        f"Spec `{s.source}`; rated speed {s.engine.rpm:g} rpm (the spec's operating point). The governor is the one "
        f"`dieselz design` gives there: {s.design.method} (R = [{', '.join(f'{v:.6g}' for v in np.ravel(c.r[0]))}]), "
        f"ζ = {s.design.damping_ratio:g}, T = {float(d.period_s[0]):.4g} s, droop {s.governor.droop_pct:g} %, "
        f"GM {_fmt(float(d.margins.gain_margin_db[0]))} dB, PM {_fmt(float(d.margins.phase_margin_deg[0]))}°.",
        f"Loop: {s.governor.speed_measurement} speed measurement, computation delay {s.governor.computation_delay} "
        f"firing(s), injection delay {s.model.injection_delay_deg:g}° crank angle; load law k = "
        f"{s.model.load_exponent:g}; mechanical losses {s.model.friction_power_pct:g} % of rated power; air limiter: "
        + (
            "none"
            if s.limiter is None
            else f"boost lag {s.limiter.boost_time_constant_s:g} s, rack {s.limiter.rack_at_zero_boost:g} at zero boost"
        )
        + f"; overspeed trip {overspeed_trip_pct(s)[0]:g} % "
        f"({overspeed_trip_pct(s)[1]}).",
        "",
    ]
    for r in res.rules:
        lines += [
            f"## {r.rule.name}: {'PASS' if r.passed else 'FAIL'}",
            "",
            f"{r.rule.title}. Source: {r.rule.source}.",
            "",
            "Sequence: " + ", ".join(f"{v * 100:g} % at {t:g} s" for t, v in r.profile) + ".",
            "",
            "| criterion | limit | measured | margin | verdict | clause |",
            "|---|---|---|---|---|---|",
        ]
        for k in r.criteria:
            note = f" ({k.note})" if k.note else ""
            lines.append(
                f"| {k.name}{note} | ≤ {_fmt(k.limit)} {k.unit} | {_fmt(k.measured)} | {_fmt(k.margin)} | "
                f"{'PASS' if k.passed else '**FAIL**'} | {k.clause} |"
            )
        lines += [
            "",
            "| step | load | speed before (rpm) | peak deviation (%) | final (rpm) | recovery (s) | "
            "rack at a limit (s) |",
            "|---|---|---|---|---|---|---|",
        ]
        for e in r.events:
            rec = (
                "never left"
                if e.reached and not e.left_band
                else "not reached"
                if not e.reached
                else "not back"
                if math.isinf(e.recovery_time_s)
                else _fmt(e.recovery_time_s)
            )
            lines.append(
                f"| {e.time_s:g} s | {e.load_before * 100:g} → {e.load_after * 100:g} % | "
                f"{_fmt(e.speed_before_rpm, 6)} | {_fmt(e.peak_deviation_rpm / s.engine.rpm * 100)} | "
                f"{_fmt(e.final_speed_rpm, 6)} | {rec} | {_fmt(e.time_at_rack_limit_s)} |"
            )
        if r.simulation.air is not None:
            lines += [
                "",
                f"Air path (smoke limit λ = {r.simulation.air.smoke_limit_lambda:g}):",
                "",
                "| step | load | lowest charge air (bar abs) | lowest λ | on the smoke limiter (s) | "
                "turbo speed (% of rated) |",
                "|---|---|---|---|---|---|",
            ]
            for e in r.events:
                a = air_of_event(r.simulation, e)
                if a is None:
                    continue
                lines.append(
                    f"| {e.time_s:g} s | {e.load_before * 100:g} → {e.load_after * 100:g} % | "
                    f"{_fmt(a['charge_air_min_bar'])} | {_fmt(a['lambda_min'])} | "
                    f"{_fmt(a['time_on_smoke_limiter_s'])} | {_fmt(a['turbo_speed_min_pct'], 3)}–"
                    f"{_fmt(a['turbo_speed_max_pct'], 3)} |"
                )
        if r.rule.notes:
            lines += [""] + [f"- {n}" for n in r.rule.notes]
        lines.append("")
    lines += capability_markdown(res)
    return "\n".join(lines)
