"""Export: the designed governor as code a governor runs, and as its parameter set.

``parameters(result)`` is the governor of ``dieselz.governor`` that ``simulate`` runs, as plain
data (coefficients, limits, the operating point, the loop it was designed for); ``c.render``
writes it as C99. The generated code does the runtime governor's arithmetic operation for
operation, with every coefficient to 17 significant digits, so that it reproduces
``simulate``'s racks to rounding (tests/test_export.py compiles it and checks).
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["parameters", "parameters_from_report", "check", "FORMAT"]

FORMAT = "dieselz-governor/1"


def parameters(result) -> dict:
    """The governor's parameter set of a ``Design`` (batch of one), JSON-ready."""
    from .. import __version__
    spec = result.spec
    c = result.controller
    method = "cancel" if c.method is None else str(np.ravel(c.method)[0])
    row = lambda a: [float(v) for v in np.asarray(a).reshape(-1, np.shape(a)[-1])[0]]  # noqa: E731
    e = spec.engine
    rack0 = float(e.rack)
    params = {
        "format": FORMAT,
        "dieselz_version": __version__,
        "engine": e.name,
        "spec": spec.source,
        "kind": "rst" if method == "place" else "pi",
        "operating_speed_rpm": float(e.rpm),
        "operating_rack": rack0,
        "rack_min": 0.0,
        "rack_max": float(e.rack_max),
        "u_min": 0.0 - rack0,
        "u_max": float(e.rack_max) - rack0,
        "period_s": float(np.ravel(result.period_s)[0]),
        "sampling": "fixed" if bool(np.ravel(result.period_overridden)[0]) else "firing",
        "speed_measurement": spec.governor.speed_measurement,
        "computation_delay_firings": int(spec.governor.computation_delay),
        "droop_rpm_per_rack": float(np.ravel(c.droop_rpm_per_rack)[0]) if c.droop_rpm_per_rack is not None else 0.0,
        "r": row(c.r), "p": row(c.p), "t": row(c.t if c.t is not None else c.r),
        "damping_ratio": float(np.ravel(c.damping_ratio)[0]),
        "gain_margin_db": _finite(result.margins.gain_margin_db),
        "phase_margin_deg": _finite(result.margins.phase_margin_deg),
        "sensitivity_peak": _finite(result.margins.sensitivity_peak),
    }
    if params["kind"] == "pi":
        r0, r1 = params["r"][:2]
        params["r0"], params["r1"] = r0, r1
        params["integral_gain"] = r0 + r1            # as dieselz.governor.PIGovernor computes it
    return params


def check(params: dict, source=None) -> dict:
    """Refuse a parameter set the code could not run exactly (SpecError naming the key): R, P
    and T finite lists of one length, P's leading coefficient not zero, finite limits."""
    from ..errors import SpecError
    problems = []
    lists = {}
    for key in ("r", "p", "t"):
        v = params.get(key)
        if not isinstance(v, list) or not v or not all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in v):
            problems.append(f"controller.{key}: must be a list of finite numbers (got {v!r:.80})")
        else:
            lists[key] = v
    if len(lists) == 3 and len({len(v) for v in lists.values()}) != 1:
        problems.append("controller.r, controller.p, controller.t: must have one length (got "
                        + ", ".join(str(len(v)) for v in lists.values()) + ")")
    if "p" in lists and lists["p"][0] == 0:
        problems.append("controller.p: its leading coefficient must not be 0")
    for key in ("operating_speed_rpm", "operating_rack", "rack_max", "period_s"):
        v = params.get(key)
        if not isinstance(v, (int, float)) or isinstance(v, bool) or not math.isfinite(v):
            problems.append(f"{key}: must be a finite number (got {v!r})")
    if params.get("kind") == "pi" and "r" in lists and len(lists["r"]) != 2:
        problems.append("controller.r: the PI has two coefficients")
    if problems:
        raise SpecError(problems, source)
    return params


def _finite(x):
    v = float(np.ravel(x)[0])
    return v if math.isfinite(v) else None


def parameters_from_report(rep: dict) -> dict:
    """The parameter set from a design's report.json (the same figures ``parameters`` takes
    from the result: report.json prints every coefficient repr-exact)."""
    from .. import __version__
    e, c, s, mg = rep["engine"], rep["controller"], rep["sampling"], rep["margins"]
    rack0 = float(e["rack"])
    rack_max = float(e.get("rack_max", 1.0))
    params = {
        "format": FORMAT, "dieselz_version": __version__, "engine": e["name"],
        "spec": rep["spec"]["source"], "kind": "rst" if c.get("method") == "place" else "pi",
        "operating_speed_rpm": float(e["rpm"]), "operating_rack": rack0, "rack_min": 0.0,
        "rack_max": rack_max, "u_min": 0.0 - rack0, "u_max": rack_max - rack0,
        "period_s": s["period_s"], "sampling": "fixed" if s["source"] == "override" else "firing",
        "speed_measurement": s.get("speed_measurement", "instant"),
        "computation_delay_firings": int(s.get("computation_delay_samples", 0)),
        "droop_rpm_per_rack": c.get("droop_rpm_per_rack") or 0.0,
        "r": list(c["r"]), "p": list(c["p"]), "t": list(c.get("t") or c["r"]),
        "damping_ratio": c["damping_ratio_target"], "gain_margin_db": mg["gain_margin_db"],
        "phase_margin_deg": mg["phase_margin_deg"], "sensitivity_peak": mg.get("sensitivity_peak"),
    }
    if params["kind"] == "pi":
        r0, r1 = params["r"][:2]
        params["r0"], params["r1"], params["integral_gain"] = r0, r1, r0 + r1
    return params
