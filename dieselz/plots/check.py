"""check.png: the load sequence of ``dieselz check`` on the nonlinear engine, every limit drawn.

For each load sequence: the speed (% of rated) through the whole sequence with each rule's
transient limits over each step's window, its recovery band about the final speed and the
recovery deadline, the overspeed trip, the permanent speed variation, the steady-state band
and the droop limits, each step's measured peak marked and numbered; below it one panel per
step, its axis scaled to that step's excursion (a dip of a fraction of a per cent is seen),
the limits beyond that axis named at its edge; the rack in force with its limits (and the air
limiter's); the load as run (and the steps a stall left unrun). Every criterion that fails is
drawn heavier and marked FAIL in the legend. Reads a ``rules.check.CheckResult`` only; no
maths here.

The artists carry gids that say what they are (``speed``, ``zoom:N``, ``transient:RULE``,
``band:RULE``, ``deadline:RULE``, ``criterion:RULE:QUANTITY``, ``stall``, ``load``,
``load-unrun``, ``peak-label``), for the tests.
"""

from __future__ import annotations

import math
from pathlib import Path

from matplotlib.collections import LineCollection
from matplotlib.lines import Line2D

from ..rules.check import load_step_caveat
from ..simulation import STEADY_WINDOW_S
from ._common import figure, outside_legend, save, style

__all__ = ["plot_check", "plot_capability"]

_SPEED = "tab:blue"
_RULE_COLORS = ("tab:red", "tab:purple", "tab:green", "tab:brown")
_DASH = 4.0
_TEXT_BOX = dict(boxstyle="round,pad=0.25", fc="white", ec="0.7", alpha=0.9, lw=0.5)


def _dashes(k, n):
    """Rule k of n: dashes whose gaps leave room for the other rules' dashes, so that lines of
    several rules at one level (two rules with the same 10 % limit) interleave, each seen."""
    if n <= 1:
        return (0.0, (_DASH, 0.5 * _DASH))
    return (k * _DASH, (_DASH, _DASH * (n - 1)))


def _limits_of(rule_result, name):
    return [k for k in rule_result.criteria if k.quantity == name]


def _fail(crits) -> str:
    return " — FAIL" if any(not c.passed for c in crits) else ""


def _lw(crits, base=1.1) -> float:
    """Heavier where a criterion is exceeded (not where it failed only for a step a stall left unrun)."""
    return 2.2 if any(not c.passed and math.isfinite(c.measured) and c.measured > c.limit for c in crits) else base


def _transient_level(e, crit, rated):
    return e.speed_before_rpm / rated * 100.0 + (-crit.limit if e.load_after > e.load_before else crit.limit)


def _recovery_text(e) -> str:
    return (
        "never left the band"
        if not e.left_band
        else "not back"
        if math.isinf(e.recovery_time_s)
        else f"back in {e.recovery_time_s:.2f} s"
    )


def _levels_text(kind, values) -> str:
    """'transient 90 %' or 'band 99-99.25 %': the off-scale levels of one kind."""
    lo, hi = min(values), max(values)
    span = f"{lo:.4g} %" if f"{lo:.4g}" == f"{hi:.4g}" else f"{lo:.4g}–{hi:.4g} %"
    return f"{kind} {span}"


_CORNERS = (
    (0.02, 0.96, "left", "top"),
    (0.98, 0.96, "right", "top"),
    (0.02, 0.04, "left", "bottom"),
    (0.98, 0.04, "right", "bottom"),
)


def _place_text(ax, renderer, text, curve, times, **kwargs):
    """Put ``text`` in the corner of ``ax`` (laid out) where it covers the fewest of the
    curve's points (``curve``: (x, y) data), no rule's line and no deadline at one of
    ``times`` (x, data); the text stays inside the axes."""
    frame = ax.get_window_extent(renderer)
    to_px = ax.transData.transform
    pts = to_px(curve)
    segs = _limit_segments_px(ax)
    best = None
    for fx, fy, ha, va in _CORNERS:
        tx = ax.text(fx, fy, text, transform=ax.transAxes, ha=ha, va=va, **kwargs)
        box = tx.get_window_extent(renderer).padded(5.0)  # clear of a line by a few pixels
        tx.remove()
        covered = sum(1 for x, y in pts if box.x0 <= x <= box.x1 and box.y0 <= y <= box.y1)
        crossed = sum(1 for x0, x1, y in segs if box.y0 < y < box.y1 and x0 < box.x1 and x1 > box.x0)
        crossed += sum(1 for x in times if box.x0 <= to_px((x, ax.get_ylim()[0]))[0] <= box.x1)
        outside = not (
            frame.x0 <= box.x0 + 2 and box.x1 - 2 <= frame.x1 and frame.y0 <= box.y0 + 2 and box.y1 - 2 <= frame.y1
        )
        key = (outside, crossed, covered)
        if best is None or key < best[0]:
            best = (key, fx, fy, ha, va)
    _, fx, fy, ha, va = best
    return ax.text(fx, fy, text, transform=ax.transAxes, ha=ha, va=va, **kwargs)


def _limit_segments_px(ax):
    """The horizontal segments of the rules' lines in ``ax`` (gids transient:, band:,
    criterion:), in display coordinates: (x0, x1, y)."""
    out = []
    for a in ax.get_children():
        if not str(a.get_gid()).startswith(("transient:", "band:", "criterion:")):
            continue
        if isinstance(a, LineCollection):
            segs = [(s[0], s[-1]) for s in a.get_segments() if len(s)]
        elif isinstance(a, Line2D):
            xy = a.get_xydata()
            segs = list(zip(xy[:-1], xy[1:]))
        else:
            continue
        to_px = a.get_transform().transform  # an axhline's x is in axes fraction
        for p, q in segs:
            if p[1] == q[1]:
                (x0, y), (x1, _) = to_px([p, q])
                out.append((min(x0, x1), max(x0, x1), y))
    return out


def _place_number(ax, renderer, text, at):
    """Number a step's peak at ``at`` (data) beside it, where no rule's line runs through the
    number and it stays inside the axes."""
    frame = ax.get_window_extent(renderer)
    segs = _limit_segments_px(ax)

    def label(dx, dy, **more):  # the label offset by (dx, dy) points, on the side it points to
        return ax.annotate(
            text,
            at,
            xytext=(dx, dy),
            textcoords="offset points",
            ha="left" if dx > 0 else "right",
            va="bottom" if dy > 0 else "top",
            fontsize=8,
            color=_SPEED,
            bbox=_TEXT_BOX,
            gid="peak-label",
            **more,
        )

    best = None
    for dy in (6, -6, 14, -14, 24, -24, 36, -36, 50, -50):
        for dx in (6, -6):
            tx = label(dx, dy)
            box = tx.get_window_extent(renderer).padded(1.0)
            tx.remove()
            crossed = sum(1 for x0, x1, y in segs if box.y0 < y < box.y1 and x0 < box.x1 and x1 > box.x0)
            outside = not (frame.x0 <= box.x0 and box.x1 <= frame.x1 and frame.y0 <= box.y0 and box.y1 <= frame.y1)
            key = (outside, crossed, abs(dy))
            if best is None or key < best[0]:
                best = (key, dx, dy)
    _, dx, dy = best
    return label(dx, dy, arrowprops=dict(arrowstyle="-", color=_SPEED, lw=0.5) if abs(dy) > 6 else None)


def _step_limits(ax_n, r, color, ls, rated, run_end, reached):
    """Rule ``r``'s limits over each step's window: the transient limits, the recovery band and
    its deadlines (each labelled in the legend once)."""
    name = r.rule.name
    transient, recovery = _limits_of(r, "peak_deviation_pct"), _limits_of(r, "recovery_time_s")
    first = {"transient": True, "band": True, "deadline": True}
    for e in reached:
        t0, t1 = e.time_s, min(e.window_end_s, run_end)
        for crit in transient:
            if not crit.applies_to(e):
                continue
            ax_n.hlines(
                _transient_level(e, crit, rated),
                t0,
                t1,
                color=color,
                ls=ls,
                lw=_lw(transient),
                gid=f"transient:{name}",
                label=(f"{name}: transient limits{_fail(transient)}" if first["transient"] else "_nolegend_"),
            )
            first["transient"] = False
        if recovery and math.isfinite(e.final_speed_rpm):
            lo = (e.final_speed_rpm - e.band_rpm) / rated * 100.0
            hi = (e.final_speed_rpm + e.band_rpm) / rated * 100.0
            ax_n.fill_between([t0, t1], [lo, lo], [hi, hi], color=color, alpha=0.08, lw=0, gid=f"band:{name}")
            # the band's edges as lines: a narrower band of another rule inside it stays seen
            ax_n.hlines(
                [lo, hi],
                t0,
                t1,
                color=color,
                ls=ls,
                lw=0.8,
                gid=f"band:{name}",
                label=(
                    f"{name}: recovery band ±{r.rule.recovery_band_pct:g} % of {r.rule.recovery_band_of}"
                    if first["band"]
                    else "_nolegend_"
                ),
            )
            first["band"] = False
            for crit in recovery:
                if t0 + crit.limit <= t1:
                    ax_n.vlines(
                        t0 + crit.limit,
                        lo - 0.5,
                        hi + 0.5,
                        color=color,
                        ls=ls,
                        lw=_lw(recovery, 1.0),
                        gid=f"deadline:{name}",
                        label=(
                            f"{name}: recovery deadline {crit.limit:g} s{_fail(recovery)}"
                            if first["deadline"]
                            else "_nolegend_"
                        ),
                    )
                    first["deadline"] = False


def _criterion_limits(ax_n, r, color, ls, rated, run_end, reached):
    """Rule ``r``'s limits on the whole run: the overspeed limit, the permanent variation, the
    steady-state band and the droop; returns its overspeed trip criterion (None without one),
    drawn once for every rule."""
    name = r.rule.name
    trip = None
    for crit in r.criteria:
        if crit.quantity == "peak_speed_pct":
            if "trip" in crit.name:
                trip = crit
            else:
                ax_n.axhline(
                    crit.limit,
                    color=color,
                    ls=ls,
                    lw=_lw([crit], 1.2),
                    gid=f"criterion:{name}:peak",
                    label=f"{name}: {crit.limit:g} % of rated ({crit.clause}){_fail([crit])}",
                )
        elif crit.quantity == "permanent_speed_variation_pct" and reached:
            ax_n.hlines(
                [100.0 - crit.limit, 100.0 + crit.limit],
                0.0,
                run_end,
                color=color,
                ls=(0, (1, 2)),
                lw=_lw([crit], 0.9),
                gid=f"criterion:{name}:permanent",
                label=f"{name}: permanent variation ±{crit.limit:g} % of rated{_fail([crit])}",
            )
        elif crit.quantity == "steady_band_pct":
            label = f"{name}: steady-state band {crit.limit:g} % (peak to peak){_fail([crit])}"
            for e in reached:
                if e.window_end_s > run_end or not math.isfinite(e.final_speed_rpm):
                    continue  # a hold the stall cut short has no steady part
                w0 = e.window_end_s - min(STEADY_WINDOW_S, 0.5 * (e.window_end_s - e.time_s))
                mid = e.final_speed_rpm / rated * 100.0
                lo, hi = mid - 0.5 * crit.limit, mid + 0.5 * crit.limit
                ax_n.plot(
                    [w0, e.window_end_s, e.window_end_s, w0, w0],
                    [lo, lo, hi, hi, lo],
                    color=color,
                    ls="-",
                    lw=_lw([crit], 0.7),
                    gid=f"criterion:{name}:steady_band",
                    label=label,
                )
                label = "_nolegend_"
        elif crit.quantity == "droop_pct":
            # the no-load speed the limit allows: the rated-load speed plus the limit, drawn
            # over the hold after the full load is thrown off (where the no-load speed is seen)
            off = [e for e in reached if e.load_after == 0.0 and e.load_before > 0.0]
            label = (
                f"{name}: droop ≤ {crit.limit:g} %: the no-load speed's limit (measured "
                f"{crit.measured:.3g} %){_fail([crit])}"
            )
            if off and math.isfinite(off[-1].final_speed_before_rpm):
                e = off[-1]
                level = e.final_speed_before_rpm / rated * 100.0 + crit.limit
                ax_n.hlines(
                    level,
                    e.time_s,
                    min(e.window_end_s, run_end),
                    color=color,
                    ls=(0, (6, 2)),
                    lw=_lw([crit], 1.0),
                    gid=f"criterion:{name}:droop",
                    label=label,
                )
            else:
                ax_n.plot([], [], color=color, ls=(0, (6, 2)), gid=f"criterion:{name}:droop", label=label)
    return trip


def _speed_panel(ax_n, rules, rated, t, n_pct, run_end, stalled):
    """The whole sequence's speed with every rule's limits; the peaks marked and numbered."""
    ax_n.set_gid("speed")
    ax_n.plot(t, n_pct, color=_SPEED, lw=1.2, label="engine speed (nonlinear)")
    trip = None
    for k, r in enumerate(rules):
        color, ls = _RULE_COLORS[k % len(_RULE_COLORS)], _dashes(k, len(rules))
        reached = [e for e in r.events if e.reached]
        _step_limits(ax_n, r, color, ls, rated, run_end, reached)
        rule_trip = _criterion_limits(ax_n, r, color, ls, rated, run_end, reached)
        if rule_trip is not None:
            trip = rule_trip
    if trip is not None:
        ax_n.axhline(
            trip.limit,
            color="black",
            ls=(0, (1, 1)),
            lw=_lw([trip], 1.2),
            gid="criterion:trip",
            label=f"overspeed trip {trip.limit:g} %{_fail([trip])}",
        )
    if stalled:
        ax_n.axvline(run_end, color="black", lw=1.5, gid="stall", label=f"stalled at {run_end:.3g} s")
    ax_n.set_ylabel("speed (% of rated)")
    lo, hi = ax_n.get_ylim()
    ax_n.set_ylim(lo - 0.04 * (hi - lo), hi + 0.08 * (hi - lo))
    lo, hi = ax_n.get_ylim()
    # each step's measured peak, numbered as its panel below (placed once the figure is laid out)
    numbers = []
    for i, e in enumerate((e for e in rules[0].events if e.reached), 1):
        if not math.isfinite(e.peak_speed_rpm):
            continue
        y = e.peak_speed_rpm / rated * 100.0
        ax_n.plot([e.peak_time_s], [y], "o", color=_SPEED, ms=5)
        numbers.append((str(i), (e.peak_time_s, y)))
    if stalled:
        ax_n.text(
            run_end,
            0.97,
            f"stalled at {run_end:.3g} s ",
            transform=ax_n.get_xaxis_transform(),
            ha="right",
            va="top",
            fontsize=8,
            bbox=_TEXT_BOX,
            gid="stall",
        )
    return numbers


def _zoom_panel(ax, i, rules, rated, t, n_pct, run_end):
    """Step ``i``'s (1, 2, ...) excursion, the axis scaled to the speed there, the limits beyond
    it named; returns its label (text, curve, levels, times) for ``_place_text``."""
    ax.set_gid(f"zoom:{i}")
    e = [ev for ev in rules[0].events if ev.reached][i - 1]
    t0, t1 = e.time_s, min(e.window_end_s, run_end)
    x0, x1 = _zoom_span(e, rated, t, n_pct, t1)
    shown = [(x, y) for x, y in zip(t, n_pct) if x0 <= x <= x1]
    ys = [y for _, y in shown]
    ylo, yhi = min(ys), max(ys)
    pad = max(0.2 * (yhi - ylo), 0.01)
    ax.plot([x for x, _ in shown], ys, color=_SPEED, lw=1.2)
    y_peak = e.peak_speed_rpm / rated * 100.0
    ax.plot([e.peak_time_s], [y_peak], "o", color=_SPEED, ms=5)
    levels, notes_below, notes_above, late, deadlines = [], [], [], [], []
    for k, r in enumerate(rules):
        color, ls = _RULE_COLORS[k % len(_RULE_COLORS)], _dashes(k, len(rules))
        e = [ev for ev in r.events if ev.reached][i - 1]  # this rule's view of the step (its band)
        _zoom_rule_limits(ax, r, e, color, ls, rated, t0, t1, x1, levels, late, deadlines)
    ax.set_xlim(x0, x1)
    # room on the side where the speed settles, for the step's figures beside its tail, short
    # of the next limit there (which would cross them)
    if e.load_after < e.load_before:
        room = min([3.0 * pad] + [0.9 * (ylo - pad - lvl) for lvl, _ in levels if lvl < ylo - pad])
        ax.set_ylim(ylo - pad - room, yhi + pad)
    else:
        room = min([3.0 * pad] + [0.9 * (lvl - yhi - pad) for lvl, _ in levels if lvl > yhi + pad])
        ax.set_ylim(ylo - pad, yhi + pad + room)
    lo, hi = ax.get_ylim()
    for lvl, what in levels:
        if lvl < lo:
            notes_below.append((what, lvl))
        elif lvl > hi:
            notes_above.append((what, lvl))
    e = [ev for ev in rules[0].events if ev.reached][i - 1]
    lines = _zoom_lines(rules, i, e, rated, y_peak, notes_below, notes_above, late)
    label = ("\n".join(lines), shown, [x for x in deadlines if x0 <= x <= x1])
    ax.set_title(f"{i}: load {100 * e.load_before:g} → {100 * e.load_after:g} % at {t0:g} s", fontsize=8)
    ax.tick_params(labelsize=7)
    ax.set_xlabel("time (s)", fontsize=7)
    if i == 1:
        ax.set_ylabel("speed (%)", fontsize=7)
    return label


def _zoom_span(e, rated, t, n_pct, t1):
    """The zoom's time axis (x0, x1) for step ``e``, whose window ends at ``t1``: until the
    speed stays within a tenth of the peak excursion of its end value, twice that, at least
    half a second (or the whole window), and a little before the step."""
    t0 = e.time_s
    sel = [k for k, x in enumerate(t) if t0 <= x <= t1]
    ts, ns = [t[k] for k in sel], [n_pct[k] for k in sel]
    end = ns[-1]
    peak = abs(e.peak_deviation_rpm) / rated * 100.0
    settled = t0
    for x, y in zip(ts, ns):
        if abs(y - end) > 0.1 * peak:
            settled = x
    span = min(t1 - t0, max(0.5, 2.0 * (settled - t0)))
    return t0 - 0.08 * span, t0 + span


def _zoom_rule_limits(ax, r, e, color, ls, rated, t0, t1, x1, levels, late, deadlines):
    """Rule ``r``'s limits in the zoom of its step ``e`` (window t0-t1, shown up to x1): the
    transient and overspeed limits and the recovery band, appended as (level, kind) to
    ``levels``; the deadlines shown to ``deadlines``, those beyond the zoom to ``late``."""
    name = r.rule.name
    for crit in _limits_of(r, "peak_deviation_pct"):
        if crit.applies_to(e):
            lvl = _transient_level(e, crit, rated)
            ax.hlines(lvl, t0, x1, color=color, ls=ls, lw=_lw([crit]), gid=f"transient:{name}")
            levels.append((lvl, "transient"))
    for crit in _limits_of(r, "peak_speed_pct"):  # the overspeed limits, in % of rated
        trip = "trip" in crit.name
        ax.axhline(
            crit.limit,
            color="black" if trip else color,
            ls=(0, (1, 1)) if trip else ls,
            lw=_lw([crit], 1.2),
            gid="criterion:trip" if trip else f"criterion:{name}:peak",
        )
        levels.append((crit.limit, "trip" if trip else "limit"))
    recovery = _limits_of(r, "recovery_time_s")
    if recovery and math.isfinite(e.final_speed_rpm):
        lo = (e.final_speed_rpm - e.band_rpm) / rated * 100.0
        hi = (e.final_speed_rpm + e.band_rpm) / rated * 100.0
        ax.fill_between([t0, x1], [lo, lo], [hi, hi], color=color, alpha=0.08, lw=0, gid=f"band:{name}")
        ax.hlines([lo, hi], t0, x1, color=color, ls=ls, lw=0.8, gid=f"band:{name}")
        levels += [(lo, "band"), (hi, "band")]
        for crit in recovery:
            if t0 + crit.limit <= x1:
                ax.axvline(t0 + crit.limit, color=color, ls=ls, lw=_lw([crit], 1.0), gid=f"deadline:{name}")
                deadlines.append(t0 + crit.limit)
            elif t0 + crit.limit <= t1 and f"{crit.limit:g} s" not in late:
                late.append(f"{crit.limit:g} s")


def _zoom_lines(rules, i, e, rated, y_peak, notes_below, notes_above, late):
    """The lines of step ``i``'s label: its peak deviation, the recovery as each rule judges it
    (each has its own band), the limits beyond the axis, and the deadlines beyond the zoom."""
    lines = [f"{e.peak_deviation_rpm / rated * 100.0:+.2f} % (peak {y_peak:.4g} %)"]
    recovered = {
        r.rule.name: _recovery_text([ev for ev in r.events if ev.reached][i - 1])
        for r in rules
        if _limits_of(r, "recovery_time_s")
    }
    if len(set(recovered.values())) == 1:
        lines.append(next(iter(recovered.values())))
    else:
        lines += [f"{name}: {text}" for name, text in recovered.items()]
    for arrow, notes in (("↓", notes_below), ("↑", notes_above)):
        if notes:
            lines.append(
                f"{arrow} "
                + ", ".join(
                    _levels_text(kind, [v for w, v in notes if w == kind])
                    for kind in ("transient", "band", "limit", "trip")
                    if any(w == kind for w, _ in notes)
                )
            )
    if late:
        lines.append("→ deadline " + ", ".join(late))
    return lines


def _air_panels(ax_p, ax_s, sim, events, t):
    """The charge air (bar absolute) with lambda and its smoke limit on a second axis; the
    turbocharger's speed, % of its speed at the operating point; each step's time on the
    smoke limiter written at the step."""
    a = sim.air
    ax_p.plot(t, a.charge_air_bar, color="tab:cyan", lw=1.1, gid="charge-air", label="charge air")
    ax_p.set_ylabel("charge air (bar abs)")
    ax_lam = ax_p.twinx()
    ax_lam.plot(t, a.air_excess_ratio, color="tab:olive", lw=1.0, gid="lambda", label="λ (air excess ratio)")
    ax_lam.axhline(
        a.smoke_limit_lambda,
        color="tab:red",
        ls="--",
        lw=1.0,
        gid="smoke-lambda",
        label=f"smoke limit λ = {a.smoke_limit_lambda:g}",
    )
    finite = [v for v in a.air_excess_ratio if v == v]
    ax_lam.set_ylim(0.0, min(max(finite) if finite else 4.0, 4.0) * 1.05)
    ax_lam.set_ylabel("λ")
    h1, l1 = ax_p.get_legend_handles_labels()
    h2, l2 = ax_lam.get_legend_handles_labels()
    ax_p.legend(h1 + h2, l1 + l2, loc="upper right", fontsize=7)
    ax_s.plot(
        t,
        [100.0 * float(v) for v in a.rotor_speed],
        color="tab:gray",
        lw=1.1,
        gid="turbo-speed",
        label="turbocharger speed",
    )
    ax_s.set_ylabel("turbo speed (%)")
    for e in events:
        if e.reached:
            on = a.time_on_limiter_s(sim.nonlinear.firing_time_s, e.time_s, e.window_end_s)
            ax_p.annotate(
                f"on limiter {on:.2g} s",
                (e.time_s, 1.0),
                xycoords=("data", "axes fraction"),
                xytext=(3, -10),
                textcoords="offset points",
                fontsize=7,
                gid="limiter-time",
            )
    ax_p.tick_params(labelbottom=False)


def _rack_panel(ax_r, sim, t):
    """The rack in force, and its limits: rack_max and rack_min, the air limiter's and the
    smoke limiter's where the spec has them."""
    nl, c = sim.nonlinear, sim.constants
    ax_r.step(t, nl.rack, where="post", color="tab:green", lw=1.0, label="rack in force")
    ax_r.axhline(c.rack_max, color="tab:red", ls="--", lw=1.0, label=f"rack_max {c.rack_max:g}")
    ax_r.axhline(c.rack_min, color="tab:red", ls="--", lw=1.0)
    if sim.boost is not None:
        ax_r.plot(t, c.rack_limit(sim.boost), color="tab:orange", lw=1.0, label="air limiter's rack limit")
    if sim.air is not None:
        ft = [float(x) for x in nl.firing_time_s]
        ax_r.step(
            ft,
            sim.air.firing_rack_limit,
            where="post",
            color="tab:orange",
            lw=1.0,
            gid="smoke-limit",
            label=f"smoke limiter's rack (λ = {sim.air.smoke_limit_lambda:g})",
        )
    ax_r.set_ylabel("rack (fraction)")


def _load_panel(ax_l, profile, hold_s, run_end):
    """The load as run, up to the end of the run; what a stall left unrun, apart (its last
    step held ``hold_s``)."""
    times, loads = [p[0] for p in profile], [100.0 * p[1] for p in profile]
    run = [k for k, x in enumerate(times) if x < run_end or (k == 0)]
    xs = [times[k] for k in run] + [run_end]
    ys = [loads[k] for k in run] + [loads[run[-1]]]
    ax_l.step(xs, ys, where="post", color="0.3", lw=1.2, gid="load", label="load as run")
    unrun = [k for k in range(len(times)) if k not in run]
    if unrun:
        end = times[-1] + hold_s
        ax_l.step(
            [run_end] + [times[k] for k in unrun] + [end],
            [ys[-1]] + [loads[k] for k in unrun] + [loads[unrun[-1]]],
            where="post",
            color="0.6",
            ls=":",
            lw=1.0,
            gid="load-unrun",
            label="planned, not run (stalled)",
        )
        ax_l.legend(loc="upper right", fontsize=7)


def _speed_legend_entries(fig):
    """The speed panels' legend handles and labels, each label once, in the order drawn."""
    handles, labels, seen = [], [], set()
    for ax in fig.axes:
        if ax.get_gid() == "speed":
            for h, lab in zip(*ax.get_legend_handles_labels()):
                if lab not in seen:
                    seen.add(lab)
                    handles.append(h)
                    labels.append(lab)
    return handles, labels


def plot_check(res, path) -> Path:
    """Draw check.png for a CheckResult and write it atomically; returns the path."""
    spec = res.spec
    rated = spec.engine.rpm
    # one block of panels per distinct sequence (the rules of one spec share one, as a rule)
    groups = {}
    for r in res.rules:
        groups.setdefault(r.profile, []).append(r)
    with style():
        n_zoom = max(1, max(sum(1 for e in rules[0].events if e.reached) for rules in groups.values()))
        air = any(rules[0].simulation.air is not None for rules in groups.values())
        per = 6 if air else 4  # with the air path: charge air and lambda, the rotor
        heights = []
        for _ in groups:
            heights += [3.0, 1.9, 1.3, 0.9] + ([1.3, 1.0] if air else [])
        fig = figure(11.0, 1.6 + 1.1 * sum(heights))
        grid = fig.add_gridspec(len(heights), n_zoom, height_ratios=heights)
        bottom = None
        labels_to_place, numbers_to_place = [], []
        for g, (profile, rules) in enumerate(groups.items()):
            ax_n = fig.add_subplot(grid[per * g, :])
            ax_r = fig.add_subplot(grid[per * g + 2, :], sharex=ax_n)
            ax_l = fig.add_subplot(grid[per * g + 3, :], sharex=ax_n)
            sim = rules[0].simulation
            nl = sim.nonlinear
            t = [float(x) for x in nl.time_s]
            n_pct = [float(x) / rated * 100.0 for x in nl.speed_rpm]
            stalled = not math.isnan(sim.stalled_at_s)
            run_end = t[-1]
            numbers_to_place.append((ax_n, _speed_panel(ax_n, rules, rated, t, n_pct, run_end, stalled)))
            verdicts = ", ".join(f"{r.rule.name} {'PASS' if r.passed else 'FAIL'}" for r in rules)
            ax_n.set_title(f"Speed through the sequence: {verdicts}")
            reached = [e for e in rules[0].events if e.reached]
            for j in range(len(reached)):
                ax_z = fig.add_subplot(grid[per * g + 1, j])
                labels_to_place.append((ax_z, _zoom_panel(ax_z, j + 1, rules, rated, t, n_pct, run_end)))
            _rack_panel(ax_r, sim, t)
            _load_panel(ax_l, profile, rules[0].rule.hold_s, run_end)
            if stalled:
                for ax in (ax_r, ax_l):
                    ax.axvline(run_end, color="black", lw=1.5, gid="stall")
            ax_r.legend(loc="upper right", fontsize=7)
            ax_l.set_ylabel("load (% of rated)")
            ax_l.set_ylim(-5, 105 if max(p[1] for p in profile) <= 1 else None)
            ax_n.tick_params(labelbottom=False)
            ax_r.tick_params(labelbottom=False)
            bottom = ax_l
            if sim.air is not None:
                _air_panels(
                    fig.add_subplot(grid[per * g + 4, :], sharex=ax_n),
                    fig.add_subplot(grid[per * g + 5, :], sharex=ax_n),
                    sim,
                    rules[0].events,
                    t,
                )
                ax_l.tick_params(labelbottom=False)
                bottom = fig.axes[-1]
        bottom.set_xlabel("time (s)")
        handles, labels = _speed_legend_entries(fig)
        outside_legend(fig, handles, labels, ncol=3, fontsize=7)
        # each step's figures in its panel, where they cover neither the curve nor a line
        fig.draw_without_rendering()
        renderer = fig.canvas.get_renderer()
        for ax_z, (text, curve, times) in labels_to_place:
            _place_text(
                ax_z, renderer, text, curve, times, fontsize=7, color=_SPEED, bbox=_TEXT_BOX, zorder=5, gid="peak-label"
            )
        for ax_n, numbers in numbers_to_place:
            for text, at in numbers:
                _place_number(ax_n, renderer, text, at)
        fig.suptitle(
            f"{spec.engine.name}: {'PASS' if res.passed else 'FAIL'} — rated {rated:g} rpm, "
            f"{spec.governor.speed_measurement} speed, delay {spec.governor.computation_delay} firing(s)\n"
            f"{load_step_caveat(spec)}"
        )
        return save(fig, path)


def plot_capability(res, path) -> Path:
    """capability.png: the largest load step within the rule's load-acceptance criteria against
    the initial load, each point named by the criterion that limits it, beside the spec's own
    sequence (check.load_steps)."""
    spec = res.spec
    with style():
        fig = figure(7.5, 4.8)
        ax = fig.add_subplot(1, 1, 1)
        rules = list(dict.fromkeys(c.rule for c in res.capability))
        for k, name in enumerate(rules):
            pts = [c for c in res.capability if c.rule == name]
            xs = [100.0 * c.initial_load for c in pts]
            ys = [100.0 * c.largest_step for c in pts]
            ax.plot(
                xs,
                ys,
                "o-",
                color=_RULE_COLORS[k % len(_RULE_COLORS)],
                gid=f"capability:{name}",
                label=f"largest step within {name}",
            )
            for c, x, y in zip(pts, xs, ys):
                if math.isnan(y):  # no steady state at this initial load: said at the foot
                    ax.annotate("no steady state", (x, 0.0), xytext=(0, 4), textcoords="offset points", fontsize=7)
                    continue
                ax.annotate(
                    c.limiting_criterion.split(",")[0], (x, y), xytext=(4, 4), textcoords="offset points", fontsize=7
                )
        start, xs, ys = 0.0, [], []
        for step in spec.check.load_steps:
            xs.append(100.0 * start)
            ys.append(100.0 * step)
            start += step
        ax.plot(xs, ys, "s", color="0.3", mfc="none", gid="sequence", label="the spec's sequence (check.load_steps)")
        ax.plot([0, 100], [100, 0], color="0.7", lw=0.8, ls=":", label="the remaining load")
        ax.set_xlabel("initial load (% of rated)")
        ax.set_ylabel("largest load step (% of rated)")
        ax.set_xlim(-5, 105)
        ax.set_ylim(0, 105)
        ax.legend(loc="upper right", fontsize=7)
        ax.set_title(f"{spec.engine.name}: load-acceptance capability\n{load_step_caveat(spec)}", fontsize=10)
        return save(fig, path)
