"""robust.png: per criterion of ``dieselz robust``, the histogram of the measured value over the
samples with its limit and pass probability, and beside it the measured value against the
varied key that decides it most (the largest |Spearman rho|), passes and failures marked.
Reads a ``robust.RobustSummary`` only; no maths here.

Gids for the tests: ``hist:J``, ``limit:J``, ``scatter:J``, ``worst:J``, ``scatter-limit:J`` (J the
criterion's position from 0).
"""

from __future__ import annotations

import math
import os

import numpy as np
from matplotlib.ticker import MaxNLocator

from ..rules.check import load_step_caveat
from ._common import figure, save, style

__all__ = ["plot_robust", "key_label"]

# the unit a spec key's name ends in (the house names carry their units)
_UNITS = (
    ("_kgm2", "kg m²"),
    ("_rad_s", "rad/s"),
    ("_kg_s", "kg/s"),
    ("_kw", "kW"),
    ("_deg", "° crank angle"),
    ("_pct", "%"),
    ("_bar", "bar abs"),
    ("_c", "°C"),
    ("_s", "s"),
    (".rpm", "rpm"),
)


def key_label(key: str) -> str:
    """The axis label of a spec key: the key with its unit (from its name; '–' for a ratio)."""
    for end, unit in _UNITS:
        if key.endswith(end):
            return f"{key} ({unit})"
    return f"{key} (–)"


def _title(c) -> str:
    lo, hi = c.interval
    p = "—" if math.isnan(c.pass_probability) else f"{c.pass_probability:.3g}"
    iv = "" if math.isnan(lo) else f" [{lo:.3g}, {hi:.3g}]"
    return f"{c.rule}: {c.name}\nP(pass) = {p}{iv} (95 % Wilson), {c.passes} of {c.samples}"


def plot_robust(summary, path):
    """Write robust.png for ``summary`` at ``path``; the path."""
    p = summary.plan
    crits = summary.criteria
    with style():
        fig = figure(11.0, 2.9 * max(len(crits), 1))
        axes = fig.subplots(max(len(crits), 1), 2, squeeze=False, width_ratios=(1.0, 1.0))
        head = f"{os.path.basename(p.source)}: {summary.done} samples ({p.sampler}, seed {p.seed})"
        if summary.partial:
            head += f" — PARTIAL: {summary.done} of {p.samples} done"
        head += "; governor " + ("held at the nominal design" if p.governor is not None else "redesigned per sample")
        if summary.nominal is not None:
            head += "\n" + load_step_caveat(summary.nominal.spec)
        fig.suptitle(head, fontsize=10)
        idx = np.array([r.index for r in summary.rows], dtype=int)
        values = p.values[idx] if idx.size else np.zeros((0, len(p.varies)))
        for j, c in enumerate(crits):
            _histogram(axes[j, 0], c, j)
            _scatter(axes[j, 1], c, j, p, values, idx)
    return save(fig, path)


def _histogram(ax, c, j):
    m = np.asarray(c.measured, dtype=float)
    finite = m[np.isfinite(m)]
    notes = []
    if np.any(np.isinf(m)):
        notes.append(f"{int(np.isinf(m).sum())} at ∞ (not back within the hold)")
    if np.any(np.isnan(m)):
        notes.append(f"{int(np.isnan(m).sum())} without a value (no check)")
    if finite.size:
        lo, hi = float(finite.min()), float(finite.max())
        if math.isfinite(c.limit):
            lo, hi = min(lo, c.limit), max(hi, c.limit)
        span = hi - lo or max(abs(hi), 1.0) * 0.05
        bins = np.linspace(lo - 0.02 * span, hi + 0.02 * span, 31)
        ax.hist(finite, bins=bins, color="tab:blue", alpha=0.75, gid=f"hist:{j}", label="samples")
    if math.isfinite(c.limit):
        ax.axvline(c.limit, color="tab:red", ls="--", lw=1.4, gid=f"limit:{j}", label=f"limit {c.limit:g} {c.unit}")
    ax.set_xlabel(f"measured ({c.unit})")
    ax.set_ylabel("samples")
    ax.yaxis.set_major_locator(MaxNLocator(integer=True))  # counts: whole numbers
    ax.set_title(_title(c), fontsize=8.5)
    if notes:
        ax.text(0.02, 0.95, "; ".join(notes), transform=ax.transAxes, va="top", fontsize=7.5)
    ax.legend(loc="upper right", fontsize=7.5)


def _scatter(ax, c, j, p, values, idx):
    top = next((kv for kv in c.correlations if not math.isnan(kv[1])), None)
    if top is None or values.shape[0] == 0:
        ax.text(
            0.5,
            0.5,
            "no rank correlation: the measured value is the same in every sample",
            ha="center",
            va="center",
            transform=ax.transAxes,
            fontsize=8,
        )
        ax.set_axis_off()
        return
    key, rho = top
    a = [v.key for v in p.varies].index(key)
    x = values[:, a]
    m = np.asarray(c.measured, dtype=float)
    ok = np.asarray(c.passed, dtype=bool)
    ax.scatter(x[ok], m[ok], s=12, color="tab:blue", label="passes", gid=f"scatter:{j}")
    bad = ~ok & np.isfinite(m)
    if np.any(bad):
        ax.scatter(x[bad], m[bad], s=14, marker="x", color="tab:red", label="fails")
    if c.worst_index is not None:
        w = int(np.searchsorted(idx, c.worst_index))
        if np.isfinite(m[w]):
            ax.scatter(
                [x[w]],
                [m[w]],
                s=70,
                facecolors="none",
                edgecolors="k",
                label=f"worst (sample {c.worst_index})",
                gid=f"worst:{j}",
            )
    if math.isfinite(c.limit):
        ax.axhline(c.limit, color="tab:red", ls="--", lw=1.2, gid=f"scatter-limit:{j}", label="limit")
    ax.set_xlabel(key_label(key))
    ax.set_ylabel(f"measured ({c.unit})")
    ax.set_title(f"against its most decisive key: Spearman ρ = {rho:+.2f}", fontsize=8.5)
    ax.legend(loc="best", fontsize=7.5)
