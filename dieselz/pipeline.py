"""The whole design pipeline of the paper, from operating points to margins and step metrics.

One code path: ``design_points`` works on arrays with a leading batch axis; ``design`` runs
a spec through it as a batch of one.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from .closedloop import ClosedLoop, StepMetrics, close_loop, step_metrics
from .design import VERIFY_DAMPING_TOL, Controller, design_controller
from .engine import LinearModel, linearise, open_loop_step_metrics
from .errors import DesignError
from .frequency import Margins, margins, open_loop
from .sampling import SampledPlant, firing_interval_s, zoh
from .spec import Spec

__all__ = ["Design", "design_points", "design"]


@dataclass(frozen=True)
class Design:
    """Everything the pipeline computes, batch-shaped (shape ``(batch,)``)."""

    model: LinearModel
    firing_interval_s: np.ndarray
    period_overridden: np.ndarray      # True where the period is not the firing interval
    plant: SampledPlant
    controller: Controller
    loop: ClosedLoop
    margins: Margins
    step: StepMetrics
    spec: Spec | None = None

    @cached_property
    def open_loop_step(self):
        """Gp(s)'s unit rack step metrics (engine.OpenLoopStep); computed on first use, as
        the report needs them and a sweep does not."""
        return open_loop_step_metrics(self.model)

    @cached_property
    def intersample_peak(self):
        """(overshoot_pct, time_s) of the shaft speed between samples, batch of one
        (closedloop.intersample_peak); NaN where there is no design. Computed on first use."""
        from .closedloop import intersample_peak
        if str(np.ravel(self.status)[0]) != "ok":
            return np.nan, np.nan
        return intersample_peak(self.model, self.plant, self.loop, self.step)

    @property
    def open_loop_rise_time_s(self) -> np.ndarray:
        """10 % to 90 % rise time of Gp(s)'s unit rack step, s."""
        return self.open_loop_step.rise_time_s

    @property
    def open_loop_settling_time_s(self) -> np.ndarray:
        """Settling time (into +-2 % for good) of Gp(s)'s unit rack step, s."""
        return self.open_loop_step.settling_time_s

    @property
    def status(self) -> np.ndarray:
        return self.controller.status

    @property
    def period_s(self) -> np.ndarray:
        return self.plant.period_s


def design_points(*, cylinders, stroke, rpm, power_kw, fuel_rate_kg_s, rack, inertia_kgm2,
                  transmission_efficiency=0.98, pressure_buildup_deg=75.0,
                  damping_ratio=0.7, period_s=None, spec=None) -> Design:
    """Run (1)-(38) for a batch of operating points (all arguments broadcast to one 1-D shape).

    ``period_s`` None (or NaN entries) means the firing interval. Points that cannot be
    designed carry their reason in ``status`` and NaN in the fields that depend on it.
    """
    args = np.broadcast_arrays(*(np.atleast_1d(np.asarray(v, dtype=float)) for v in (
        cylinders, stroke, rpm, power_kw, fuel_rate_kg_s, rack, inertia_kgm2,
        transmission_efficiency, pressure_buildup_deg, damping_ratio,
        np.nan if period_s is None else period_s)))
    (cyl, strk, rpm_, pkw, mf, rk, J, eta, alpha, zeta, period) = (np.ravel(a) for a in args)
    model = linearise(rpm_, pkw, mf, rk, J, eta, alpha)
    firing = firing_interval_s(cyl, strk, model.omega_rad_s)
    overridden = np.isfinite(period)
    T = np.where(overridden, period, firing)
    plant = zoh(model.gain_rpm_per_rack, model.t1_s, model.t2_s, T)
    ctrl = design_controller(plant, zeta)
    loop = close_loop(plant, ctrl)
    # Never call a point "ok" whose own closed loop is unstable or off the target damping
    # (possible only far outside the model's time scales, where rounding takes over).
    # The damping is checked where the pair is well apart (|Im z| > 1e-3 |1 - z|): near the
    # break-in point, where the pair coalesces, eigenvalues are only good to sqrt(eps).
    pair = ctrl.target_poles[..., 0]
    with np.errstate(invalid="ignore"):
        apart = np.abs(pair.imag) > 1e-3 * np.abs(1.0 - pair)
        on_target = np.abs(loop.damping_ratio - zeta) <= VERIFY_DAMPING_TOL
        verified = loop.stable & (on_target | ~apart)
    unreliable = (ctrl.status == "ok") & ~verified
    if np.any(unreliable):
        ctrl = replace(ctrl, status=np.where(unreliable, "numerically_unreliable", ctrl.status))
    num, den = open_loop(plant, ctrl)
    marg = margins(num, den, T)
    step = step_metrics(loop, T)
    return Design(model=model, firing_interval_s=firing, period_overridden=overridden,
                  plant=plant, controller=ctrl, loop=loop, margins=marg, step=step, spec=spec)


def design(spec: Spec) -> Design:
    """Design the governor for one spec (a batch of one). Raises DesignError if impossible."""
    from .design import REASONS
    e, m, d = spec.engine, spec.model, spec.design
    result = design_points(
        cylinders=e.cylinders, stroke=e.stroke, rpm=e.rpm, power_kw=e.power_kw,
        fuel_rate_kg_s=e.fuel_rate_kg_s, rack=e.rack, inertia_kgm2=e.inertia_kgm2,
        transmission_efficiency=m.transmission_efficiency,
        pressure_buildup_deg=m.pressure_buildup_deg,
        damping_ratio=d.damping_ratio, period_s=d.period_s, spec=spec)
    status = str(result.status[0])
    if status != "ok":
        raise DesignError(status, f"{spec.engine.name}: no design at damping {d.damping_ratio:g}, "
                                  f"T = {float(result.period_s[0]):.6g} s: {REASONS[status]}")
    return result
