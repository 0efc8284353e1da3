"""Compliance under uncertainty: the class rules' check (``rules.check.run_check``) over a
sample of specs whose uncertain keys are drawn from stated distributions.

A plan (``plan``) holds the nominal spec's TOML tables, the varied keys with their
distributions (``parse_distribution``), the sample's values (the unit cube of
``scipy.stats.qmc`` drawn once from the seed, each column through its distribution's inverse
CDF) and the governor held (the nominal design's parameter set, or None: redesigned per
sample). ``evaluate(plan, indices)`` checks the samples at those indices, each one a spec
written as TOML and read back through the spec's own parser (so every rule between keys
applies); ``run`` evaluates fixed chunks of indices, in this process or in local processes,
and merges them in index order, so that a sample's result depends only on the seed and its
index. ``summarise`` gives per criterion the pass probability with its 95 % Wilson score
interval, the 1 %, 50 % and 99 % points of the measured value, the worst sample and the
Spearman rank correlation of each varied key with the measured value.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import dataclass, field

import numpy as np

from .axes import VARY_KEYS, check_vary_key, parse_number
from .errors import DieselzError, SpecError

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10
    import tomli as tomllib

__all__ = [
    "DISTRIBUTIONS",
    "SAMPLERS",
    "DEFAULT_SAMPLER",
    "DEFAULT_SEED",
    "CHUNK_SAMPLES",
    "Vary",
    "parse_distribution",
    "parse_vary",
    "read_vary_file",
    "RobustPlan",
    "plan",
    "unit_cube",
    "evaluate",
    "Row",
    "run",
    "wilson_interval",
    "summarise",
    "sample_spec_text",
    "robust_report",
    "robust_markdown",
]

DISTRIBUTIONS = ("uniform", "normal", "lognormal", "triangular", "pct")
SAMPLERS = ("mc", "lhs", "sobol")
# Latin hypercube by default: each key's range is stratified into N equal-probability bins, each
# hit once, so a monotone response's mean (a pass probability among them) is estimated with a
# variance no larger than plain Monte Carlo's (McKay, Beckman and Conover 1979; Stein 1987), at
# any N (Sobol's balance needs N a power of 2).
DEFAULT_SAMPLER = "lhs"
DEFAULT_SEED = 1
CHUNK_SAMPLES = 4  # samples a task: fixed, so the split does not depend on the processes
# the two-sided 95 % normal quantile of the Wilson score interval: scipy.stats.norm.ppf(0.975)
Z_95 = 1.959963984540054
QUANTILES = (0.01, 0.5, 0.99)
# the unit cube's values are kept inside (0, 1) by this much, so that an unbounded
# distribution's inverse CDF stays finite
_U_EDGE = 2.0**-53

# The keys of [turbocharger] that may vary (all its numbers), and the default each takes where
# the spec leaves it out (None: no single default, give the value in the spec to vary it by pct).
_TURBO_DEFAULTS = {
    "time_constant_s": "DEFAULT_TIME_CONSTANT_S",
    "smoke_limit_lambda": "DEFAULT_SMOKE_LIMIT_LAMBDA",
    "charge_air_temperature_c": "DEFAULT_CHARGE_AIR_TEMPERATURE_C",
    "air_excess_ratio": None,
    "volumetric_efficiency": None,
    "knee_lambda": None,
    "part_load": None,
    "charge_air_pressure_bar": None,
    "charge_air_pressure_part_load_bar": None,
}
# keys the nonlinear engine reads that a linear sweep does not (axes.VARY_KEYS has the others)
_NONLINEAR_KEYS = ("engine.rack_max", "actuator.rate_limit_per_s") + tuple(f"turbocharger.{k}" for k in _TURBO_DEFAULTS)


def robust_keys() -> tuple:
    """The spec keys a robustness run can vary: every number of axes.VARY_KEYS (but
    design.period_s: check runs the governor once per firing) and the keys only the nonlinear
    engine reads (engine.rack_max, the actuator's rate limit, the numbers of [turbocharger])."""
    from .spec import key_kind

    return tuple(k for k in VARY_KEYS if key_kind(k) != "str" and k != "design.period_s") + _NONLINEAR_KEYS


@dataclass(frozen=True)
class Vary:
    """One varied spec key: its distribution (``kind`` and ``args``: uniform (lo, hi), normal
    (mu, sigma), lognormal (mu, sigma of ln x, scipy.stats.lognorm's s = sigma, scale =
    exp(mu)), triangular (lo, mode, hi); pct is a uniform about the nominal value) as given in
    ``text``, and whether the key takes whole numbers (a sample rounded to the nearest)."""

    key: str
    text: str
    kind: str
    args: tuple
    integer: bool = False

    def frozen(self):
        """The scipy.stats distribution."""
        from scipy import stats

        a = self.args
        if self.kind == "uniform":
            return stats.uniform(loc=a[0], scale=a[1] - a[0])
        if self.kind == "normal":
            return stats.norm(loc=a[0], scale=a[1])
        if self.kind == "lognormal":
            return stats.lognorm(s=a[1], scale=math.exp(a[0]))
        return stats.triang(c=(a[1] - a[0]) / (a[2] - a[0]), loc=a[0], scale=a[2] - a[0])

    def support(self) -> tuple:
        """((lo, lo attained), (hi, hi attained)) of the distribution's support."""
        a = self.args
        if self.kind == "normal":
            return (-math.inf, False), (math.inf, False)
        if self.kind == "lognormal":
            return (0.0, False), (math.inf, False)
        return (a[0], True), (a[-1], True)

    def values(self, u) -> np.ndarray:
        """The distribution's inverse CDF at the unit-cube column ``u`` (rounded for a key of
        whole numbers)."""
        x = self.frozen().ppf(np.clip(np.asarray(u, dtype=float), _U_EDGE, 1.0 - _U_EDGE))
        return np.round(x) if self.integer else x


_ARGS = {
    "uniform": ("LO", "HI"),
    "normal": ("MU", "SIGMA"),
    "lognormal": ("MU", "SIGMA"),
    "triangular": ("LO", "MODE", "HI"),
    "pct": ("P",),
}


def parse_distribution(key: str, text: str, nominal, label: str | None = None, integer: bool = False) -> Vary:
    """The ``Vary`` of ``KIND:ARGS`` for ``key`` (``nominal``: the spec's value, which pct
    varies about; None where the spec has none). SpecError naming ``label`` (default: the
    key) for an unknown distribution or a bad number."""
    label = label or key
    kind, _, rest = text.strip().partition(":")
    kind = kind.strip()
    if kind not in _ARGS:
        raise SpecError(
            [
                f"{label}: unknown distribution {kind!r} (expected uniform:LO:HI, normal:MU:SIGMA, "
                f"lognormal:MU:SIGMA, triangular:LO:MODE:HI or pct:±P)"
            ]
        )
    names = _ARGS[kind]
    parts = rest.split(":") if rest.strip() else []
    if len(parts) != len(names):
        form = ":".join((kind,) + names)
        raise SpecError([f"{label}: expected {form} (got {text.strip()!r})"])
    if kind == "pct":
        p_text = re.sub(r"^\s*(±|\+-|\+/-)", "", parts[0])
        if p_text == parts[0]:
            raise SpecError([f"{label}: expected pct:±P (or pct:+-P) (got {text.strip()!r})"])
        p = parse_number(label, "P", p_text)
        if not p > 0.0:
            raise SpecError([f"{label}: P must be > 0 % (got {p:g})"])
        if nominal is None:
            raise SpecError([f"{label}: the spec gives no value to vary by pct: give the key in the spec, or LO:HI"])
        ends = sorted((nominal * (1.0 - p / 100.0), nominal * (1.0 + p / 100.0)))
        if ends[0] == ends[1]:
            raise SpecError([f"{label}: pct of a value of 0 is no range: give uniform:LO:HI"])
        return Vary(key, text.strip(), "uniform", tuple(ends), integer)
    args = tuple(parse_number(label, n, v) for n, v in zip(names, parts))
    if kind in ("normal", "lognormal") and not args[1] > 0.0:
        raise SpecError([f"{label}: SIGMA must be > 0 (got {args[1]:g})"])
    if kind == "uniform" and not args[0] < args[1]:
        raise SpecError([f"{label}: LO must be below HI (got {args[0]:g}, {args[1]:g})"])
    if kind == "triangular" and not (args[0] <= args[1] <= args[2] and args[0] < args[2]):
        raise SpecError([f"{label}: expected LO <= MODE <= HI with LO < HI (got {', '.join(f'{a:g}' for a in args)})"])
    return Vary(key, text.strip(), kind, args, integer)


def _check_support(v: Vary, label: str) -> None:
    """SpecError unless the spec's own rule for the key accepts every value of the support: its
    ends (an unbounded end as the largest float, an end not attained as the nearest float
    inside it) and, for a key of whole numbers, every whole number between them."""
    from .spec import check_value

    (lo, lo_in), (hi, hi_in) = v.support()
    probes = []
    for end, attained, inward in ((lo, lo_in, math.inf), (hi, hi_in, -math.inf)):
        if math.isinf(end):
            probe = math.copysign(np.finfo(float).max, end)
        else:
            probe = end if attained else math.nextafter(end, inward)
        probes.append((end, probe))
    if v.integer and all(math.isfinite(e) for e, _ in probes):
        ints = range(int(round(lo)), int(round(hi)) + 1)
        if len(ints) <= 10_000:
            probes = [(k, k) for k in ints]
    for end, probe in probes:
        value = int(round(probe)) if v.integer and math.isfinite(probe) else probe
        problems = check_value(v.key, value)
        if problems:
            where = f"is unbounded {'below' if end < 0 else 'above'}" if math.isinf(end) else f"reaches {end:g}"
            raise SpecError(
                [f"{label}: {v.text}: the distribution's support {where}, outside the key's range: {problems[0]}"]
            )


def _nominal(spec, key):
    """The value of ``key`` in ``spec`` (a default taken where the spec leaves it out: the
    turbocharger's from ``airpath``), or None where it has none."""
    section, _, name = key.partition(".")
    table = getattr(spec, section)
    if table is None:  # an optional table the spec leaves out ([actuator]): no value to go round
        return None
    value = getattr(table, name)
    if value is None and section == "turbocharger":
        from . import airpath

        default = _TURBO_DEFAULTS.get(name)
        return None if default is None else float(getattr(airpath, default))
    return value


def parse_vary(spec, text: str, prefix: str = "") -> Vary:
    """The ``Vary`` of ``KEY=DIST`` for ``spec``, its support checked by the spec's rule for
    the key. Messages name ``prefix`` (the CLI's option) and the key."""
    key, eq, rest = text.partition("=")
    if not eq:
        raise SpecError([f"{prefix}{text!r}: expected KEY=DIST (e.g. engine.inertia_kgm2=pct:±50)"])
    return vary_of(spec, key.strip(), rest, f"{prefix}{key.strip()}")


def vary_of(spec, key: str, dist: str, label: str | None = None) -> Vary:
    """The ``Vary`` of ``key`` over the distribution ``dist`` for ``spec`` (``parse_vary``)."""
    from .spec import key_kind

    label = label or key
    keys = robust_keys()
    if key not in keys:
        if key == "design.period_s":
            raise SpecError([f"{label}: check runs the governor once per firing, so a sample has no period to vary"])
        try:
            check_vary_key(key, label)  # its reason for a key that cannot vary (engine.name)
        except SpecError as exc:
            if "unknown spec key" not in exc.problems[0]:
                raise
            raise SpecError([f"{label}: unknown spec key (expected one of {', '.join(keys)})"]) from None
        raise SpecError([f"{label}: not a number: a robustness run varies numbers (one of {', '.join(keys)})"])
    if key.startswith("turbocharger.") and spec.turbocharger is None:
        raise SpecError([f"{label}: the spec has no [turbocharger] (the air path) to vary"])
    v = parse_distribution(key, dist, _nominal(spec, key), label, key_kind(key) == "int")
    _check_support(v, label)
    return v


def read_vary_file(spec, path, label: str | None = None) -> list:
    """The ``Vary`` of each ``KEY = "DIST"`` of the TOML table in ``path`` (dotted keys, or
    tables: [engine] inertia_kgm2 = "pct:±50"). SpecError naming ``label`` (default: the path)."""
    where = label or str(path)
    try:
        with open(path, "rb") as fh:
            data = tomllib.load(fh)
    except FileNotFoundError:
        raise SpecError(["no such file"], where) from None
    except OSError as exc:
        raise SpecError([f"cannot read: {exc.strerror}"], where) from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise SpecError([f"TOML syntax error: {exc}"], where) from None
    out = []

    def walk(prefix, table):
        for k, v in table.items():
            name = f"{prefix}{k}"
            if isinstance(v, dict):
                walk(f"{name}.", v)
            elif isinstance(v, str):
                out.append(vary_of(spec, name, v, f"{where}: {name}"))
            else:
                raise SpecError([f'{name}: expected a distribution as text, e.g. "pct:±50" (got {v!r:.60})'], where)

    walk("", data)
    if not out:
        raise SpecError(['no KEY = "DIST" in the file'], where)
    return out


def unit_cube(sampler: str, samples: int, dims: int, seed: int) -> np.ndarray:
    """The (samples, dims) points in [0, 1)^dims of ``sampler`` (mc, lhs or sobol, scrambled)
    from scipy.stats.qmc, seeded by ``seed``."""
    import warnings

    from scipy.stats import qmc

    rng = np.random.default_rng(seed)
    if sampler == "mc":
        return rng.random((samples, dims))
    if sampler == "lhs":
        return qmc.LatinHypercube(d=dims, rng=rng).random(samples)
    if sampler == "sobol":
        with warnings.catch_warnings():  # the balance warning of an N that is not a power of 2
            warnings.simplefilter("ignore", UserWarning)
            return qmc.Sobol(d=dims, scramble=True, rng=rng).random(samples)
    raise SpecError([f"sampler: must be one of {', '.join(SAMPLERS)} (got {sampler!r})"])


@dataclass(frozen=True)
class RobustPlan:
    """What every sample needs: the nominal spec's tables and source, the varied keys, the
    sample's values (samples, keys), the rules, the held governor's parameter set (None:
    redesigned per sample) and the names of every criterion (rule, criterion)."""

    tables: dict
    source: str
    varies: tuple
    values: np.ndarray
    rules: tuple
    governor: dict | None
    criteria: tuple
    sampler: str
    seed: int
    allow_implausible: bool = False

    @property
    def samples(self) -> int:
        return int(self.values.shape[0])


def _spec_tables(spec) -> dict:
    """The TOML tables of the spec's file (``spec.source``), as written: each sample changes only
    the varied keys, and the spec's own defaults apply to the rest."""
    try:
        with open(spec.source, "rb") as fh:
            return tomllib.load(fh)
    except (OSError, TypeError, tomllib.TOMLDecodeError) as exc:
        raise SpecError([f"cannot read the spec's tables back: {exc}"], spec.source) from None


def plan(
    spec,
    rule_names,
    varies,
    samples: int,
    sampler=DEFAULT_SAMPLER,
    seed=DEFAULT_SEED,
    redesign=False,
    allow_implausible=False,
    nominal_design=None,
) -> RobustPlan:
    """The plan of a run (SpecError for no varied key, a key varied twice or ``samples`` < 1;
    the rules' own refusals come from the nominal check the caller runs). The held governor
    is the parameter set of ``nominal_design`` (default: designed here at ``spec``)."""
    from .rules import rule

    problems = []
    if not varies:
        problems.append("vary: give at least one key and its distribution")
    keys = [v.key for v in varies]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        problems.append(f"vary: {', '.join(twice)} given more than once")
    if not isinstance(samples, int) or samples < 1:
        problems.append(f"samples: must be a whole number >= 1 (got {samples!r})")
    if sampler not in SAMPLERS:
        problems.append(f"sampler: must be one of {', '.join(SAMPLERS)} (got {sampler!r})")
    if problems:
        raise SpecError(problems)
    rules = tuple(dict.fromkeys(rule_names))
    criteria = tuple((r, c.name) for r in rules for c in rule(r).criteria)
    cube = unit_cube(sampler, samples, len(varies), seed)
    values = np.column_stack([v.values(cube[:, j]) for j, v in enumerate(varies)])
    governor = None
    if not redesign:
        from .governor.params import parameters
        from .pipeline import design

        governor = parameters(design(spec) if nominal_design is None else nominal_design)
    return RobustPlan(
        tables=_spec_tables(spec),
        source=spec.source or spec.engine.name,
        varies=tuple(varies),
        values=values,
        rules=rules,
        governor=governor,
        criteria=criteria,
        sampler=sampler,
        seed=int(seed),
        allow_implausible=allow_implausible,
    )


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        return repr(v) if math.isfinite(v) else ("nan" if math.isnan(v) else ("inf" if v > 0 else "-inf"))
    if isinstance(v, str):
        return json.dumps(v, ensure_ascii=False)  # a TOML basic string: JSON's escapes are TOML's
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"no TOML form for {type(v).__name__}")


def sample_spec_text(p: RobustPlan, index: int) -> str:
    """The spec of sample ``index`` as TOML: the nominal spec's keys, the varied ones replaced
    (every float written repr-exact, so that reading it back gives the same numbers)."""
    tables = {s: dict(t) for s, t in p.tables.items()}
    for v, x in zip(p.varies, p.values[index]):
        section, _, name = v.key.partition(".")
        tables.setdefault(section, {})[name] = int(x) if v.integer else float(x)
    lines = [
        f"# sample {index} of dieselz robust on {p.source}: seed {p.seed}, sampler {p.sampler}",
        "# " + ", ".join(f"{v.key} ~ {v.text}" for v in p.varies),
    ]
    for section, table in tables.items():
        lines += ["", f"[{section}]"] + [f"{k} = {_toml_value(x)}" for k, x in table.items()]
    return "\n".join(lines) + "\n"


@dataclass(frozen=True)
class Row:
    """One sample's check: per criterion (in ``RobustPlan.criteria``'s order) its measured
    value, margin and verdict; ``reason`` why the sample has no check ("" where it has one:
    its spec invalid, no design, the run refused), every criterion then failed and NaN."""

    index: int
    measured: tuple
    margin: tuple
    passed: tuple
    reason: str = ""

    @property
    def all_passed(self) -> bool:
        return all(self.passed)


def _failed(i: int, n: int, exc) -> "Row":
    reason = "; ".join(getattr(exc, "problems", None) or [str(exc)])
    return Row(i, (math.nan,) * n, (math.nan,) * n, (False,) * n, reason or type(exc).__name__)


def _sample_governors(p: RobustPlan, indices) -> tuple:
    """({index: (spec, governor Design)}, {index: failed Row}): each sample's spec read through
    ``spec.parse_spec`` and its governor, held (``fixed.held_designs``, the chunk's loops in one
    batch) or designed at it."""
    from .fixed import held_design, held_designs
    from .pipeline import design
    from .spec import parse_spec

    specs, failed = {}, {}
    for i in map(int, indices):
        try:
            specs[i] = parse_spec(sample_spec_text(p, i), f"sample {i}", allow_implausible=p.allow_implausible)
        except DieselzError as exc:
            failed[i] = _failed(i, len(p.criteria), exc)
    if p.governor is not None and specs:
        try:
            return dict(zip(specs, zip(specs.values(), held_designs(list(specs.values()), p.governor)))), failed
        except DieselzError:
            pass  # one of them refused: each on its own below, to say which
    ready = {}
    for i, spec in specs.items():
        try:
            ready[i] = (spec, design(spec) if p.governor is None else held_design(spec, p.governor))
        except DieselzError as exc:
            failed[i] = _failed(i, len(p.criteria), exc)
    return ready, failed


def evaluate(p: RobustPlan, indices) -> list:
    """The ``Row`` of each sample of ``indices``, checked as ``run_check`` does, every sample's
    load sequences run in one batch of the compiled firing loop (``simulate_batch``)."""
    from .rules.check import profile_of, rule, run_check, sequence_options
    from .simulation import simulate_batch

    ready, failed = _sample_governors(p, indices)
    rules = [rule(name) for name in dict.fromkeys(p.rules)]
    sequences = {}  # (sample, load sequence) -> the first rule that runs it, as run_check takes it
    for i, (spec, _governor) in ready.items():
        for r in rules:
            sequences.setdefault((i, profile_of(r, spec)), r)
    keys = list(sequences)
    sims = simulate_batch([(*ready[i], sequence_options(sequences[i, prof], prof)) for i, prof in keys])
    runs = {i: {} for i in ready}
    for (i, prof), sim in zip(keys, sims):
        runs[i][prof] = sim
    rows = []
    n = len(p.criteria)
    for i in map(int, indices):
        if i in failed:
            rows.append(failed[i])
            continue
        spec, governor = ready[i]
        try:
            res = run_check(spec, list(p.rules), design=governor, runs=runs[i])
        except DieselzError as exc:
            rows.append(_failed(i, n, exc))
            continue
        ks = [k for r in res.rules for k in r.criteria]
        rows.append(
            Row(
                i,
                tuple(float(k.measured) for k in ks),
                tuple(float(k.margin) for k in ks),
                tuple(bool(k.passed) for k in ks),
            )
        )
    return rows


class RunStopped(Exception):
    """The run stopped before its last sample, for a reason that is not the user's: a sample
    whose check raised what is not a DieselzError (a bug: ``index`` names it), or a cluster
    lost mid-run (``index`` None). ``rows``: the samples done, a valid partial result."""

    def __init__(self, reason: str, index=None, rows=()):
        super().__init__(reason)
        self.reason, self.index, self.rows = reason, index, list(rows)

    def __reduce__(self):  # a worker's exception crosses a process pool or a cluster pickled
        return (RunStopped, (self.reason, self.index, self.rows))

    def with_rows(self, rows) -> "RunStopped":
        return RunStopped(self.reason, self.index, _merged(list(rows) + self.rows))


def _bug(index, exc) -> RunStopped:
    return RunStopped(f"sample {index}: internal error (a bug): {type(exc).__name__}: {exc}", index)


def evaluate_chunk(p: RobustPlan, indices) -> list:
    """``evaluate``, the chunk's samples in one batch; where that raises what is not a
    DieselzError, each sample alone, to find the one that does: RunStopped naming it, with
    the rows of the samples before it (or naming the chunk's first sample, and the batch,
    where each sample alone goes through: a bug of the batch, not kept quiet)."""
    try:
        return evaluate(p, indices)
    except Exception as exc:
        if len(indices) == 1:
            raise _bug(int(indices[0]), exc) from exc
        batch_error = exc
    rows = []
    for i in map(int, indices):
        try:
            rows += evaluate(p, [i])
        except Exception as exc:
            raise RunStopped(_bug(i, exc).reason, i, rows) from exc
    first, last = int(indices[0]), int(indices[-1])
    reason = _bug(first, batch_error).reason.replace(
        f"sample {first}:", f"samples {first}-{last} in one batch (each alone runs):", 1
    )
    raise RunStopped(reason, first) from batch_error


def _chunks(samples: int, size: int = CHUNK_SAMPLES) -> list:
    return [range(a, min(a + size, samples)) for a in range(0, samples, size)]


_WORKER_PLAN = None


def _worker_start(p):
    import signal

    global _WORKER_PLAN
    _WORKER_PLAN = p
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's: it keeps what is done


def _worker_evaluate(indices):
    return evaluate_chunk(_WORKER_PLAN, indices)


# How long a Dask scheduler's address may take to answer before the run is refused.
CONNECT_TIMEOUT_S = 10.0
# Samples a task on a cluster: "each task suffers about 1 ms of overhead" at the scheduler
# (the Dask distributed documentation's front page), so a task of 64 samples, some seconds of
# work, keeps that below 0.1 % (a sample's result does not depend on its chunk).
CLUSTER_CHUNK_SAMPLES = 64
CLUSTER_EXTRA = "pip install 'dieselz[cluster]'"


def run(p: RobustPlan, jobs: int = 1, progress=None, scheduler: str | None = None) -> tuple:
    """(rows in index order, interrupted): ``evaluate`` over fixed chunks of the sample's
    indices, in this process (``jobs`` 1), in ``jobs`` local processes, or on the Dask
    distributed cluster whose scheduler is at the address ``scheduler``. ``progress(done,
    total)`` is called after each chunk. A KeyboardInterrupt (Ctrl-C, SIGTERM) stops the run
    and returns the chunks done with ``interrupted`` True; a bug in a sample, or a cluster lost,
    raises RunStopped with them."""
    if scheduler is not None:
        return _run_on_cluster(p, scheduler, progress)
    chunks = _chunks(p.samples)
    rows, done = [], 0
    interrupted = False
    if jobs <= 1 or len(chunks) < 2:
        try:
            for c in chunks:
                rows += evaluate_chunk(p, c)
                done += len(c)
                if progress is not None:
                    progress(done, p.samples)
        except KeyboardInterrupt:
            interrupted = True
        except RunStopped as stop:
            raise stop.with_rows(rows) from None
        return _merged(rows), interrupted
    import multiprocessing
    from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait

    methods = multiprocessing.get_all_start_methods()
    ctx = multiprocessing.get_context("fork" if "fork" in methods else "spawn")
    pool = ProcessPoolExecutor(min(jobs, len(chunks)), mp_context=ctx, initializer=_worker_start, initargs=(p,))
    try:
        pending = {pool.submit(_worker_evaluate, c): len(c) for c in chunks}
        while pending:
            finished, _ = wait(pending, return_when=FIRST_COMPLETED)
            for f in finished:
                rows += f.result()
                done += pending.pop(f)
            if progress is not None:
                progress(done, p.samples)
    except KeyboardInterrupt:
        interrupted = True
    except RunStopped as stop:
        # the chunks running finish and are kept; those not started are cancelled
        pool.shutdown(wait=True, cancel_futures=True)
        for f in pending:
            if f.done() and not f.cancelled() and f.exception() is None:
                rows += f.result()
        raise stop.with_rows(rows) from None
    finally:
        pool.shutdown(wait=not interrupted, cancel_futures=True)
    return _merged(rows), interrupted


def cluster_client(scheduler: str):
    """A dask.distributed Client of the scheduler at ``scheduler`` (SpecError where the extra is
    not installed or the address does not answer within CONNECT_TIMEOUT_S)."""
    try:
        from distributed import Client
    except ImportError:
        raise SpecError(
            [f"scheduler: a Dask cluster needs the cluster extra, which is not installed ({CLUSTER_EXTRA})"]
        ) from None
    try:
        client = Client(scheduler, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError, ValueError) as exc:
        raise SpecError(
            [f"scheduler: {scheduler!r} did not answer within {CONNECT_TIMEOUT_S:g} s ({type(exc).__name__}: {exc})"]
        ) from None
    try:
        client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
    except (OSError, TimeoutError) as exc:
        client.close()
        raise SpecError(
            [f"scheduler: {scheduler!r} has no worker after {CONNECT_TIMEOUT_S:g} s ({type(exc).__name__})"]
        ) from None
    return client


def _run_on_cluster(p: RobustPlan, scheduler: str, progress) -> tuple:
    """``run`` on a Dask cluster: the plan sent to every worker once, a task a chunk of at most
    CLUSTER_CHUNK_SAMPLES samples and at least four tasks a worker thread (so that the last
    tasks do not leave threads idle). A chunk's rows come from its one future, whatever worker
    ran it: the scheduler reruns the tasks of a worker that dies elsewhere, and a sample is
    counted once, by its index."""
    from distributed import as_completed

    client = cluster_client(scheduler)
    threads = max(1, sum(client.nthreads().values()))
    chunks = _chunks(p.samples, max(1, min(CLUSTER_CHUNK_SAMPLES, -(-p.samples // (4 * threads)))))
    rows, done, interrupted = {}, 0, False
    try:
        plan_on_workers = client.scatter(p, broadcast=True)
        futures = client.map(evaluate_chunk, [plan_on_workers] * len(chunks), chunks, pure=False)
        for future in as_completed(futures):
            for row in future.result():
                rows[row.index] = row
            done = len(rows)
            if progress is not None:
                progress(done, p.samples)
    except KeyboardInterrupt:
        interrupted = True
    except RunStopped as stop:
        raise stop.with_rows(rows.values()) from None
    except Exception as exc:  # the scheduler lost, a task that failed on every worker it was sent to
        raise RunStopped(
            f"the cluster at {scheduler} failed: {type(exc).__name__}: {exc}", None, _merged(list(rows.values()))
        ) from exc
    finally:
        client.close()
    return _merged(list(rows.values())), interrupted


def _merged(rows) -> list:
    return sorted(rows, key=lambda r: r.index)


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple:
    """The Wilson score interval (lo, hi) of a binomial proportion: the p0 whose score test
    |p_hat - p0| <= z sqrt(p0 (1 - p0) / n) accepts (E. B. Wilson, JASA 22 (1927) 209-212).
    (nan, nan) for no trials."""
    if trials <= 0:
        return (math.nan, math.nan)
    n, ph = float(trials), successes / trials
    denom = 1.0 + z * z / n
    centre = (ph + z * z / (2.0 * n)) / denom
    half = z / denom * math.sqrt(ph * (1.0 - ph) / n + z * z / (4.0 * n * n))
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass(frozen=True)
class CriterionSummary:
    rule: str
    name: str
    unit: str
    limit: float
    passes: int
    samples: int
    pass_probability: float
    interval: tuple
    quantiles: tuple  # the measured value's 1 %, 50 %, 99 % points (of the samples with a value)
    worst_index: int | None  # the sample of least margin (None: no sample has a margin)
    worst_measured: float
    worst_margin: float
    correlations: tuple  # (key, Spearman rho) sorted by |rho|, NaN last
    measured: np.ndarray = field(repr=False, default=None)  # per sample done, in index order
    passed: np.ndarray = field(repr=False, default=None)  # per sample done: the check's verdict


@dataclass(frozen=True)
class RobustSummary:
    plan: RobustPlan
    rows: tuple
    interrupted: bool
    passes: int
    pass_probability: float
    interval: tuple
    criteria: tuple
    invalid: tuple  # (index, reason) of the samples without a check
    nominal: object = None  # the nominal spec's CheckResult
    stopped: str = ""  # why a partial run stopped ("" where Ctrl-C did, or it is whole)

    @property
    def done(self) -> int:
        return len(self.rows)

    @property
    def partial(self) -> bool:
        return self.done < self.plan.samples

    @property
    def warnings(self) -> tuple:
        """The nominal check's warnings (``CheckResult.warnings``): what its model leaves out or
        makes optimistic, which every sample's check shares."""
        return () if self.nominal is None else tuple(self.nominal.warnings)


def _spearman(x, y) -> float:
    from scipy.stats import spearmanr

    keep = ~np.isnan(y)
    x, y = x[keep], y[keep]
    if x.size < 3 or np.all(x == x[0]) or np.all(y == y[0]):
        return math.nan
    return float(spearmanr(x, y).statistic)


def summarise(p: RobustPlan, rows, interrupted=False, nominal=None, stopped: str = "") -> RobustSummary:
    """Per criterion and over all: the pass probability (the share of the samples done that
    pass), its 95 % Wilson interval, the measured value's quantiles (numpy's inverted CDF: a
    sample's value, defined with infinite ones), the worst sample and the rank correlations."""
    from .rules import rule

    n = len(rows)
    idx = np.array([r.index for r in rows], dtype=int)
    values = p.values[idx] if n else np.zeros((0, len(p.varies)))
    measured = np.array([r.measured for r in rows], dtype=float).reshape(n, len(p.criteria))
    margin = np.array([r.margin for r in rows], dtype=float).reshape(n, len(p.criteria))
    passed = np.array([r.passed for r in rows], dtype=bool).reshape(n, len(p.criteria))
    crits = []
    for j, (rname, cname) in enumerate(p.criteria):
        spec_crit = next(c for c in rule(rname).criteria if c.name == cname)
        limit = nominal_limit(nominal, rname, cname)
        k = int(passed[:, j].sum())
        m = measured[:, j]
        have = m[~np.isnan(m)]
        qs = (
            tuple(float(v) for v in np.quantile(have, QUANTILES, method="inverted_cdf"))
            if have.size
            else (math.nan,) * 3
        )
        mg = margin[:, j]
        if np.all(np.isnan(mg)):
            worst = None
        else:
            worst = int(np.nanargmin(mg))  # the first of equal margins: the lowest index
        cors = [(v.key, _spearman(values[:, a], m)) for a, v in enumerate(p.varies)]
        cors.sort(key=lambda kv: (math.isnan(kv[1]), -abs(kv[1]) if not math.isnan(kv[1]) else 0.0))
        crits.append(
            CriterionSummary(
                rule=rname,
                name=cname,
                unit=spec_crit.unit,
                limit=limit,
                passes=k,
                samples=n,
                pass_probability=k / n if n else math.nan,
                interval=wilson_interval(k, n),
                quantiles=qs,
                worst_index=None if worst is None else int(idx[worst]),
                worst_measured=math.nan if worst is None else float(m[worst]),
                worst_margin=math.nan if worst is None else float(mg[worst]),
                correlations=tuple(cors),
                measured=m,
                passed=passed[:, j].copy(),
            )
        )
    all_ok = int(passed.all(axis=1).sum()) if n else 0
    return RobustSummary(
        plan=p,
        rows=tuple(rows),
        interrupted=interrupted,
        passes=all_ok,
        pass_probability=all_ok / n if n else math.nan,
        interval=wilson_interval(all_ok, n),
        criteria=tuple(crits),
        invalid=tuple((r.index, r.reason) for r in rows if r.reason),
        nominal=nominal,
        stopped=stopped,
    )


def nominal_limit(nominal, rname, cname) -> float:
    """The criterion's limit as the nominal check judged it (the overspeed trip resolved)."""
    if nominal is not None:
        for r in nominal.rules:
            if r.rule.name == rname:
                for k in r.criteria:
                    if k.name == cname:
                        return float(k.limit)
    return math.nan


def bug_file(index: int) -> str:
    """The file of the spec of a sample whose check met a bug."""
    return f"bug-sample-{index}.toml"


def worst_file(rname: str, j: int) -> str:
    """The file name of the worst sample's spec of criterion ``j`` (from 1) of rule ``rname``."""
    return f"worst-{re.sub(r'[^A-Za-z0-9.-]+', '-', rname)}-{j}.toml"


def _num(x):
    from .jsonvalues import finite_or_none

    return finite_or_none(x)


def robust_report(s: RobustSummary, worst_paths=None, governor_path=None, files=()) -> dict:
    """robust.json: the run (seed, sampler, the varied keys), the samples done, the pass
    probability of every criterion of every rule together and each criterion's own."""
    from ._version import __version__

    p = s.plan
    worst_paths = worst_paths or {}
    return {
        "dieselz_version": __version__,
        "spec": p.source,
        "rules": list(p.rules),
        "governor": "held: designed at the nominal spec" if p.governor is not None else "redesigned per sample",
        "governor_file": governor_path,
        "seed": p.seed,
        "sampler": p.sampler,
        "vary": [{"key": v.key, "distribution": v.text, "kind": v.kind, "args": list(v.args)} for v in p.varies],
        "samples": s.done,
        "samples_planned": p.samples,
        "partial": s.partial,
        "stopped": s.stopped or None,
        "warnings": list(s.warnings),
        "pass_probability": _num(s.pass_probability),
        "interval": [_num(s.interval[0]), _num(s.interval[1])],
        "interval_method": "Wilson score, 95 %",
        "invalid_samples": [{"index": i, "reason": why} for i, why in s.invalid],
        "criteria": [
            {
                "rule": c.rule,
                "name": c.name,
                "unit": c.unit,
                "limit": _num(c.limit),
                "passes": c.passes,
                "pass_probability": _num(c.pass_probability),
                "interval": [_num(c.interval[0]), _num(c.interval[1])],
                "quantiles": {f"{100 * q:g}%": _num(v) for q, v in zip(QUANTILES, c.quantiles)},
                "worst_sample": c.worst_index,
                "worst_measured": _num(c.worst_measured),
                "worst_margin": _num(c.worst_margin),
                "worst_spec": worst_paths.get((c.rule, c.name)),
                "rank_correlation": [{"key": k, "spearman_rho": _num(r)} for k, r in c.correlations],
            }
            for c in s.criteria
        ],
        "files": list(files),
    }


def _fmt(x, digits=4):
    if x is None or (isinstance(x, float) and math.isnan(x)):
        return "—"
    if isinstance(x, float) and math.isinf(x):
        return "∞" if x > 0 else "-∞"
    return f"{x:.{digits}g}"


def robust_markdown(s: RobustSummary, worst_paths=None) -> str:
    """robust.md: partial or not first, then what the model makes optimistic (the nominal
    check's warnings), the run, then per criterion its pass probability with the interval,
    quantiles, the worst sample and the keys that decide."""
    p = s.plan
    worst_paths = worst_paths or {}
    lines = [f"# {p.source}: compliance under uncertainty, {', '.join(p.rules)}", ""]
    if s.partial:
        why = f"the run stopped: {s.stopped}" if s.stopped else "the run was interrupted"
        lines += [f"> **Partial result: {s.done} samples done of {p.samples} ({why}).**", ""]
    if s.warnings:
        lines += ["The check of the nominal spec warns (every sample is checked on the same model):", ""]
        lines += [f"> **{w}**" for w in s.warnings] + [""]
    lo, hi = s.interval
    lines += [
        f"Every criterion of every rule passes in {s.passes} of {s.done} samples: pass probability "
        f"{_fmt(s.pass_probability)}, 95 % Wilson score interval [{_fmt(lo)}, {_fmt(hi)}].",
        "",
        f"Sampler {p.sampler} (scipy.stats.qmc), seed {p.seed}; the governor "
        + ("held: the one designed at the nominal spec." if p.governor is not None else "redesigned at each sample."),
        "",
        "| key | distribution |",
        "|---|---|",
    ]
    lines += [f"| {v.key} | {v.text} |" for v in p.varies]
    lines.append("")
    if s.invalid:
        lines += [f"{len(s.invalid)} sample(s) have no check (each counted a failure of every criterion):", ""]
        lines += [f"- sample {i}: {why}" for i, why in s.invalid[:10]]
        if len(s.invalid) > 10:
            lines.append(f"- and {len(s.invalid) - 10} more (robust.json lists them)")
        lines.append("")
    lines += [
        "| rule | criterion | limit | pass probability | 95 % interval | 1 % | 50 % | 99 % | worst (sample) | "
        "decided by (Spearman ρ) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in s.criteria:
        top = c.correlations[0] if c.correlations else None
        by = "—" if top is None or math.isnan(top[1]) else f"{top[0]} ({top[1]:+.2f})"
        worst = "—" if c.worst_index is None else f"{_fmt(c.worst_measured)} ({c.worst_index})"
        lines.append(
            f"| {c.rule} | {c.name} | ≤ {_fmt(c.limit)} {c.unit} | {_fmt(c.pass_probability)} | "
            f"[{_fmt(c.interval[0])}, {_fmt(c.interval[1])}] | {_fmt(c.quantiles[0])} | {_fmt(c.quantiles[1])} | "
            f"{_fmt(c.quantiles[2])} | {worst} | {by} |"
        )
    lines += [
        "",
        "The interval is Wilson's score interval at 95 % over the samples done (for a Latin hypercube or Sobol "
        "sample, whose points are not independent, it is conservative for a monotone response). The quantiles are "
        "sample values (numpy's inverted CDF). ρ is Spearman's rank correlation of each varied key with the "
        "measured value over the samples with one; the worst sample is the one of least margin (limit − measured), "
        "its spec written as a file that `dieselz check` reproduces"
        + (" with the held governor, governor.json beside it." if p.governor is not None else "."),
        "",
    ]
    for c in s.criteria:
        path = worst_paths.get((c.rule, c.name))
        if path is None:
            continue
        cors = ", ".join(f"{k} {r:+.2f}" if not math.isnan(r) else f"{k} —" for k, r in c.correlations)
        lines.append(f"- {c.rule}, {c.name}: worst `{path}`; ρ: {cors}")
    lines.append("")
    return "\n".join(lines)
