"""dieselz robust: the class rules' check over a sample of what the spec does not know."""

from __future__ import annotations

import gc
import math
import os

import click

from ..errors import RequirementFailed, SpecError
from ._group import (
    EXIT_BAD_INPUT,
    EXIT_BUG,
    EXIT_INTERRUPTED,
    REQUIRE_PREFIX,
    _allow_implausible,
    _err,
    _load_spec,
    _make_dir,
    _out_dir,
    _writing,
    allow_implausible_option,
    debug_option,
    main,
    naming_options,
    out_option,
)

# robust.SAMPLERS and robust.DEFAULT_SAMPLER, DEFAULT_SEED (robust imports numpy; the CLI
# module may not: tests/test_robust.py keeps them in step)
SAMPLERS = ("mc", "lhs", "sobol")
DEFAULT_SAMPLER = "lhs"
DEFAULT_SEED = 1
GOVERNOR_FILE = "governor.json"


@main.command("robust")
@click.argument("spec_file", metavar="FILE", type=click.Path(dir_okay=True))
@click.option(
    "--rule",
    "rules",
    multiple=True,
    metavar="NAME",
    help="A rule to check each sample against (repeatable): iacs-m3.1, iacs-m3.2, iso8528-5:G1, :G2, :G3.",
)
@click.option(
    "--vary",
    "vary",
    multiple=True,
    metavar="KEY=DIST",
    help="A spec key and its distribution (repeatable): uniform:LO:HI, normal:MU:SIGMA, "
    "lognormal:MU:SIGMA (MU and SIGMA of ln x, as scipy.stats.lognorm with s = SIGMA, "
    "scale = exp(MU)), triangular:LO:MODE:HI, or pct:±P (uniform within ±P % of the spec's "
    "value; pct:+-P too). E.g. engine.inertia_kgm2=pct:±50.",
)
@click.option(
    "--vary-file",
    "vary_file",
    type=click.Path(dir_okay=False),
    default=None,
    metavar="F.toml",
    help='More --vary from a TOML table of KEY = "DIST" (e.g. [engine] inertia_kgm2 = "pct:±50").',
)
@click.option("--samples", type=int, default=100, show_default=True, metavar="N", help="Samples to check, N >= 1.")
@click.option(
    "--sampler",
    type=click.Choice(SAMPLERS),
    default=DEFAULT_SAMPLER,
    show_default=True,
    help="mc (plain Monte Carlo), lhs (Latin hypercube) or sobol (scrambled), from scipy.stats.qmc.",
)
@click.option("--seed", type=int, default=DEFAULT_SEED, show_default=True, help="The sampler's seed.")
@click.option(
    "--redesign",
    is_flag=True,
    help="Design the governor at each sample (is the design method robust?) instead of holding the one "
    "designed at the nominal spec (what ships).",
)
@click.option("--jobs", type=int, default=1, show_default=True, metavar="N", help="Local processes.")
@click.option(
    "--scheduler",
    metavar="ADDRESS",
    default=None,
    help="Run the samples on the Dask distributed cluster whose scheduler is at ADDRESS (e.g. "
    "tcp://10.0.0.5:8786), in place of local processes: the same results, byte for byte. Needs "
    "pip install 'dieselz[cluster]'; an address that does not answer in 10 s is refused.",
)
@click.option(
    "--require",
    "requirements",
    multiple=True,
    metavar="EXPR",
    help="A gate on the result, e.g. 'pass_probability>=0.99' (also interval_lo, interval_hi: the 95 % "
    "interval's ends); exit 1 when one fails, after writing everything.",
)
@out_option()
@click.option("--json", "as_json", is_flag=True, help="Print robust.json on stdout, and nothing else.")
@click.option("--no-plots", is_flag=True, help="Skip robust.png.")
@click.option("--quiet", "-q", is_flag=True, help="No progress on stderr.")
@allow_implausible_option
@debug_option
def robust_command(
    spec_file,
    rules,
    vary,
    vary_file,
    samples,
    sampler,
    seed,
    redesign,
    jobs,
    scheduler,
    requirements,
    out,
    as_json,
    no_plots,
    quiet,
):
    """Check FILE against class rules over a sample of the spec keys it does not know.

    Each --vary key is drawn from its distribution: a unit-cube sample of --sampler made once
    from --seed, each column through the distribution's inverse CDF, so that a sample's values
    depend only on the seed and its index. Each sample is the spec with those values, read
    through the spec's own parser (every rule between keys applies), checked as `dieselz
    check` does with the governor designed at the nominal spec held (or --redesign). A
    sample whose spec is invalid, or has no design, fails every criterion, its reason kept. A
    distribution whose support leaves the key's valid range is refused before any sample runs.

    Per criterion of every rule: the pass probability with its 95 % Wilson score interval,
    the 1 %, 50 % and 99 % points of the measured value, the worst sample (least margin)
    written as a spec file (with the held governor beside it as governor.json: `dieselz check
    WORST.toml --rule R --controller governor.json` reproduces it), and Spearman's rank
    correlation of each varied key with the measured value. Writes robust.md, robust.json and
    robust.png. Ctrl-C keeps the samples done as a partial result, which the files say.

    Exit 0, 1 when a --require fails (after writing everything), 2 for bad input, 130 when
    interrupted (after writing the partial result).
    """
    from ..gates import Column, parse_requirement

    if samples < 1:
        raise SpecError([f"--samples: must be >= 1 (got {samples})"])
    if jobs < 1:
        raise SpecError([f"--jobs: must be >= 1 (got {jobs})"])
    if scheduler is not None and jobs != 1:
        raise SpecError(["--jobs and --scheduler: give one (the cluster's workers are its processes)"])
    columns = [
        Column("pass_probability", "number", "the share of samples passing every criterion of every rule"),
        Column("interval_lo", "number", "the 95 % Wilson interval's lower end"),
        Column("interval_hi", "number", "the 95 % Wilson interval's upper end"),
    ]
    gates = [parse_requirement(t, columns, REQUIRE_PREFIX) for t in requirements]
    if not rules:
        raise SpecError(["--rule: give at least one rule (dieselz check --list-rules lists them)"])
    from .. import robust as R
    from ..rules.check import run_check

    spec = _load_spec(spec_file)
    varies = [R.parse_vary(spec, t, "--vary ") for t in vary]
    if vary_file is not None:
        varies += R.read_vary_file(spec, vary_file, f"--vary-file {vary_file}")
    if not varies:
        raise SpecError(["--vary: give at least one KEY=DIST (or --vary-file)"])
    keys = [v.key for v in varies]
    twice = sorted({k for k in keys if keys.count(k) > 1})
    if twice:
        raise SpecError([f"--vary: {', '.join(twice)} given more than once"])
    if scheduler is not None:  # refused before the nominal check and any sample
        with naming_options({"scheduler": "--scheduler"}):
            R.cluster_client(scheduler).close()
    from .._alloc import keep_freed_memory

    keep_freed_memory()  # the firing loop's output buffers, a few MB a chunk, reused
    nominal = run_check(spec, list(rules))  # the rules' own refusals, before any sample
    gc.freeze()  # the imports' and the loaded loop's objects, out of the collector's passes (check_cmd)
    p = R.plan(
        spec,
        rules,
        varies,
        samples,
        sampler,
        seed,
        redesign=redesign,
        allow_implausible=_allow_implausible(),
        nominal_design=nominal.design,
    )
    rows, interrupted, stopped = _run(R, p, jobs, quiet, scheduler)
    summary = R.summarise(p, rows, interrupted, nominal, stopped.reason if stopped else "")
    bug = None if stopped is None else stopped.index
    files = _write(summary, spec_file, out, no_plots, as_json, R, bug)
    for f in files:
        _err(f"wrote {f}")
    if stopped is not None:
        _err(f"dieselz: {stopped.reason}; the partial result of {summary.done} of {samples} samples is written")
        # a bug is exit 3; a cluster lost is the address's failure, as one that never answers
        click.get_current_context().exit(EXIT_BUG if bug is not None else EXIT_BAD_INPUT)
    if interrupted:
        _err(f"dieselz: interrupted: the partial result of {summary.done} of {samples} samples is written")
        click.get_current_context().exit(EXIT_INTERRUPTED)
    lo, hi = summary.interval
    if not as_json:
        _echo_summary(summary)
    values = {"pass_probability": summary.pass_probability, "interval_lo": lo, "interval_hi": hi}
    failed = [g for g in gates if not bool(g.holds(values[g.column]))]
    if failed:
        raise RequirementFailed(
            "; ".join(f"{g}: {g.column} = {values[g.column]:.6g} over {summary.done} samples" for g in failed)
        )


def _echo_summary(summary) -> None:
    """The terminal's summary: the model's warnings first, then the pass probabilities."""
    lo, hi = summary.interval
    for w in summary.warnings:
        click.echo(f"note: {w}")
    click.echo(
        f"pass probability {summary.pass_probability:.4g} [{lo:.4g}, {hi:.4g}] (95 % Wilson) over {summary.done} samples"
    )
    for c in summary.criteria:
        click.echo(f"  {c.pass_probability:.4g}  {c.rule}: {c.name}")


def _run(R, p, jobs, quiet, scheduler) -> tuple:
    """(rows, interrupted, the RunStopped that stopped the run or None)."""
    with naming_options({"scheduler": "--scheduler"}):
        try:
            return (*R.run(p, jobs, None if quiet else _Counter(), scheduler), None)
        except R.RunStopped as exc:
            return exc.rows, True, exc


def _write(summary, spec_file, out, no_plots, as_json, R, bug=None) -> list:
    """robust.md, robust.json, robust.png, the worst samples' specs and the held governor into
    the output directory, and the spec of sample ``bug`` where one met a bug; the paths
    written."""
    from ..files import write_text
    from ..io.report import to_json

    p = summary.plan
    out_dir = _out_dir(spec_file, out)
    _make_dir(out_dir)
    names = {}
    for rname in p.rules:
        crits = [c for c in summary.criteria if c.rule == rname]
        for j, c in enumerate(crits, 1):
            names[(c.rule, c.name)] = R.worst_file(rname, j)
    bug_file = None if bug is None else R.bug_file(bug)
    outputs = ("robust.md", "robust.json", "robust.png", GOVERNOR_FILE) + tuple(names.values())
    outputs += () if bug_file is None else (bug_file,)
    files, worst_paths = [], {}
    governor_path = os.path.join(out_dir, GOVERNOR_FILE) if p.governor is not None else None
    with _writing(out_dir, outputs) as stage:
        for c in summary.criteria:
            if c.worst_index is None:
                continue
            name = names[(c.rule, c.name)]
            write_text(os.path.join(stage.path, name), R.sample_spec_text(p, c.worst_index))
            worst_paths[(c.rule, c.name)] = os.path.join(out_dir, name)
        if governor_path is not None:
            write_text(os.path.join(stage.path, GOVERNOR_FILE), to_json(p.governor))
            files.append(governor_path)
        files += sorted(set(worst_paths.values()))
        if bug_file is not None:
            write_text(os.path.join(stage.path, bug_file), R.sample_spec_text(p, bug))
            files.append(os.path.join(out_dir, bug_file))
        if not no_plots:
            from ..plots.robust import plot_robust

            plot_robust(summary, os.path.join(stage.path, "robust.png"))
            files.append(os.path.join(out_dir, "robust.png"))
        files += [os.path.join(out_dir, "robust.md"), os.path.join(out_dir, "robust.json")]
        write_text(os.path.join(stage.path, "robust.md"), R.robust_markdown(summary, worst_paths))
        text = to_json(R.robust_report(summary, worst_paths, governor_path, files))
        write_text(os.path.join(stage.path, "robust.json"), text)
    if as_json:
        click.echo(text, nl=False)
    return files


class _Counter:
    """Progress on stderr: one redrawn line on a terminal, otherwise a line every 10 %."""

    def __init__(self):
        stream = click.get_text_stream("stderr")
        try:
            self.tty = stream.isatty()
        except (AttributeError, ValueError):
            self.tty = False
        self.decile = -1

    def __call__(self, done, total):
        if self.tty:
            click.echo(f"\rrobust: {done}/{total} samples", nl=done >= total, err=True)
            return
        decile = math.floor(10 * done / total)
        if decile != self.decile:
            self.decile = decile
            _err(f"robust: {done}/{total} samples")
