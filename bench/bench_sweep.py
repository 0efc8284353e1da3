"""`make bench`: dieselz's vectorised sweep against a python-control loop, side by side.

1. Throughput at 100, 1,000 and 10,000 points of a period sweep of the 5RTA58 (0.02 to
   0.6 s, damping 0.7), all the sweep's columns, on the paper's ideal loop and (a second
   line, in the same run) on the mean-speed + one-firing-delay loop (a fourth-order plant): dieselz's chunked core (Sweep.chunks:
   discretisation, gain solve, Diophantine, margins, step metrics) on every point, and the
   python-control loop (bench/pycontrol_loop.py: c2d, brentq for the gain,
   stability_margins, step_info, one point at a time) on an evenly spaced subsample of
   the same points, reported per point. Medians of several repeats.
2. Chunk size: the core's throughput at several CHUNK_POINTS.
3. Whole process: `dieselz sweep engines/5rta58.toml --period 0.02:0.6:10000 --format csv
   --output FILE`, wall time from spawn to exit, median of several runs.
4. A governor held fixed (issue "Robustness"): a 10,000-point --load sweep of the 5RTA58,
   redesigned at every point against the governor designed at the spec's point held fixed
   (--fixed: no gain solve, but a linear load step beside the set-point step), side by side.
5. Worker processes (issue "Performance"): the same 200,000-point CSV sweep, whole process,
   with --jobs 1 and with every core, the two files compared byte for byte; and
   `dieselz design engines/5rta58.toml` with its four PNGs (drawn in forked workers) and with
   --no-plots, whole process.
6. Memory: a 1,000,000-point sweep (CSV streamed to /dev/null) in a subprocess; its peak
   resident set size from getrusage(RUSAGE_CHILDREN), and its wall time.
7. The issue "Performance"'s table, each row beside its target (medians of five or more,
   interleaved where two sides are compared): the core on 100,000 points of the ideal and of
   the mean + one-firing-delay loop, in a fresh process a run (with glibc's default malloc,
   and interleaved with those, with the sweep command's setting, dieselz/_alloc.py), the
   1,000,000-point CSV sweep to a file (and its ratio to the python-control loop's per-point
   time of section 1), design with and without its PNGs; beside each, interleaved with it, the
   same row of the code the issue measured (ISSUE_CODE, from this clone's git history), and
   the target scaled by how much slower than in the issue's figures that code ran that row:
   the machine's speed in this run, row by row. With --docs the measured figures, each beside its
   target, replace docs/performance.md's tables (between the markers DOCS_BEGIN and DOCS_END).
8. dieselz robust: the CPU a sample of the W6L20 set under UR M3.2 and ISO 8528-5 G2 in a run of
   1,000, and the wall time of 2,000 samples on a distributed.LocalCluster of two workers
   against --jobs 2.

Not a test: it prints numbers. Run with .venv/bin/python bench/bench_sweep.py [--quick] [--docs],
or make bench [BENCH_ARGS=--docs].
"""

from __future__ import annotations

import argparse
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SPEC = ROOT / "engines" / "5rta58.toml"
GENSET = ROOT / "engines" / "w6l20-genset.toml"
DIESELZ = Path(sys.executable).with_name("dieselz")
sys.path.insert(0, str(HERE))

from dieselz import sweep as sw  # noqa: E402
from dieselz.pipeline import design_points  # noqa: E402
from dieselz.spec import load_spec  # noqa: E402

PERIOD = (0.02, 0.6)
DAMPING = 0.7


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def real_loop(spec):
    """The spec with the mean-speed measurement and a one-firing computation delay."""
    import dataclasses

    return dataclasses.replace(
        spec, governor=dataclasses.replace(spec.governor, speed_measurement="mean", computation_delay=1)
    )


def dieselz_core(spec, n):
    sweep = sw.Sweep.from_options([spec], period=f"{PERIOD[0]}:{PERIOD[1]}:{n}", damping=str(DAMPING))

    def run():
        for _chunk in sweep.chunks():
            pass

    return run


def _model_of(spec):
    """(Ks, T1, T2) of Gp(s) (6) at the spec's operating point: the loop's plant."""
    e, m = spec.engine, spec.model
    model = design_points(
        cylinders=e.cylinders,
        stroke=e.stroke,
        rpm=e.rpm,
        power_kw=e.power_kw,
        fuel_rate_kg_s=e.fuel_rate_kg_s,
        rack=e.rack,
        inertia_kgm2=e.inertia_kgm2,
        transmission_efficiency=m.transmission_efficiency,
        pressure_buildup_deg=m.pressure_buildup_deg,
    ).model
    return float(model.gain_rpm_per_rack[0]), float(model.t1_s[0]), float(model.t2_s[0])


def pycontrol_point(*args, **kwargs):
    """bench/pycontrol_loop.py's, imported on first use: a ``--core-probe`` process loads no
    python-control."""
    from pycontrol_loop import pycontrol_point as point

    return point(*args, **kwargs)


def pycontrol_loop(spec, n, sample):
    """The python-control loop over ``sample`` evenly spaced points of the n-point sweep."""
    index = np.unique(np.linspace(0, n - 1, min(sample, n)).round().astype(int))
    periods = np.linspace(PERIOD[0], PERIOD[1], n)[index]
    ks, t1, t2 = _model_of(spec)

    def run():
        for T in periods:
            pycontrol_point(ks, t1, t2, float(T), DAMPING)

    return run, len(periods)


def process_wall(args, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        times.append(time.perf_counter() - t0)
    return statistics.median(times), min(times), max(times)


def peak_rss_mib(args):
    """Run ``args`` in a fresh child of a fresh Python, so RUSAGE_CHILDREN is that run's alone."""
    probe = (
        "import resource, subprocess, sys, time\n"
        "t0 = time.perf_counter()\n"
        "subprocess.run(sys.argv[1:], check=True, stdout=subprocess.DEVNULL)\n"
        "wall = time.perf_counter() - t0\n"
        "print(resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss, wall)\n"
    )
    out = subprocess.run([sys.executable, "-c", probe, *args], check=True, capture_output=True, text=True)
    kib, wall = out.stdout.split()
    return int(kib) / 1024.0, float(wall)


TARGET_REPEATS = 5  # the issue's table: medians of at least five

# The code the performance issue's "now" column was measured on: main as the issue was filed
# (2026-12-13), before the loop options (which is why the issue's mean + one-firing row says
# "(new)"). Run beside this code in the same run (section 7), it tells the speed of the hour:
# each target scaled by how much slower than the issue's figure that code runs now.
ISSUE_CODE = "ae93e02db7db974ed758daf1ecc68257493c2730"
# the issue's "now" column: the ideal core (us a point), the 1M-point CSV sweep, design with its
# PNGs and with --no-plots (s); the mean + one-firing row had none, and is scaled as the ideal core
ISSUE_NOW = {"ideal": 12.0, "sweep": 16.4, "design": 1.7, "no-plots": 0.15}
# that code's console script, refusing to run any other dieselz (python -c puts the working
# directory first on sys.path: run from this clone, it would import this clone's dieselz)
ISSUE_CLI = (
    "import os, pathlib, sys, dieselz\n"
    "tree = pathlib.Path(os.environ['DIESELZ_BENCH_TREE']).resolve()\n"
    "assert pathlib.Path(dieselz.__file__).resolve().is_relative_to(tree), dieselz.__file__\n"
    "from dieselz.cli import main\n"
    "sys.exit(main())"
)


def issue_code_tree(tmp):
    """ISSUE_CODE's dieselz/ unpacked under ``tmp`` from this clone's history (git archive);
    the directory to put on PYTHONPATH, or None (and why) where git or the commit is missing."""
    import io
    import tarfile

    try:
        tar = subprocess.run(
            ["git", "-C", str(ROOT), "archive", "--format=tar", ISSUE_CODE, "dieselz"], check=True, capture_output=True
        ).stdout
    except (OSError, subprocess.CalledProcessError) as exc:
        return None, f"git archive {ISSUE_CODE[:7]} failed ({exc}): a clone with the history is needed"
    tree = Path(tmp) / "issue-code"
    with tarfile.open(fileobj=io.BytesIO(tar)) as archive:
        archive.extractall(tree, filter="data") if hasattr(tarfile, "data_filter") else archive.extractall(tree)
    # its bytecode, as `make bench` compiles this code's: with PYTHONDONTWRITEBYTECODE each of
    # its processes compiled it again (34 ms of a --no-plots run, measured by review)
    subprocess.run([sys.executable, "-m", "compileall", "-q", str(tree)], check=True)
    return tree, None


def process_cpu(args, repeats):
    """Median CPU time (user + system) of a whole process, ``args`` then a fresh output
    directory, from getrusage(RUSAGE_CHILDREN)."""
    import resource

    times = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(repeats):
            before = resource.getrusage(resource.RUSAGE_CHILDREN)
            subprocess.run(args + [os.path.join(tmp, str(i))], check=True, capture_output=True)
            after = resource.getrusage(resource.RUSAGE_CHILDREN)
            times.append(after.ru_utime - before.ru_utime + after.ru_stime - before.ru_stime)
    return statistics.median(times)


def check_cpu_in_process(repeats):
    """Median CPU time of ``run_check`` on the W6L20 set under UR M3.2 in this process, after a
    first call that imports and loads the compiled firing loop."""
    from dieselz.rules.check import run_check

    spec = load_spec(GENSET)
    run_check(spec, ["iacs-m3.2"])
    times = []
    for _ in range(repeats):
        t0 = time.process_time()
        run_check(spec, ["iacs-m3.2"])
        times.append(time.process_time() - t0)
    return statistics.median(times)


ROBUST_VARY = [
    "--vary",
    "engine.inertia_kgm2=pct:±50",
    "--vary",
    "turbocharger.time_constant_s=pct:±30",
    "--vary",
    "model.injection_delay_deg=uniform:0:20",
]


def robust_rows(opts):
    """8. dieselz robust (the issue "Compliance under uncertainty"): the CPU a sample (a run of
    N samples less a run of 1, whole processes, --jobs 1, N = 1,000 as the issue's target
    says), and the wall time of M = 2,000 samples with --jobs 2 and on a distributed.LocalCluster
    of two worker processes started beforehand (medians, interleaved), against the issue's
    targets."""
    n = 40 if opts.quick else 1000
    m = 200 if opts.quick else 2000
    reps = 3
    base = [str(DIESELZ), "robust", str(GENSET), "--rule", "iacs-m3.2", "--rule", "iso8528-5:G2"]
    base += ROBUST_VARY + ["-q", "--no-plots", "--out"]
    one = process_cpu(base[:-1] + ["--samples", "1", "--out"], reps)
    many = process_cpu(base[:-1] + ["--samples", str(n), "--out"], reps)
    per_sample = (many - one) / (n - 1)
    print("8. dieselz robust, the W6L20 set, UR M3.2 + ISO 8528-5 G2, three keys varied")
    print(f"   CPU a sample: {1e3 * per_sample:.1f} ms ({n} samples {many:.2f} s, 1 sample {one:.2f} s, --jobs 1)")
    from distributed import LocalCluster

    cluster = LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    try:
        with tempfile.TemporaryDirectory() as tmp:
            args = base[:-2] + ["--samples", str(m)]
            walls = interleaved_walls(
                {
                    "jobs2": (args + ["--jobs", "2", "--out", os.path.join(tmp, "j")], None, None),
                    "cluster": (
                        args + ["--scheduler", cluster.scheduler_address, "--out", os.path.join(tmp, "c")],
                        None,
                        None,
                    ),
                },
                reps,
            )
    finally:
        cluster.close()
    ratio = walls["cluster"] / walls["jobs2"]
    print(
        f"   {m} samples: --jobs 2 {walls['jobs2']:.2f} s, LocalCluster of 2 workers {walls['cluster']:.2f} s ({ratio:.2f}x)"
    )
    return [
        (
            f"`dieselz robust` (W6L20, UR M3.2 + G2, three keys), CPU a sample in a run of {n}",
            f"{1e3 * per_sample:.1f} ms",
            "-",
            "≤ 20 ms",
            per_sample <= 0.020,
            "-",
            None,
        ),
        (
            f"the same, {m} samples on a LocalCluster of 2 workers against `--jobs 2`, wall",
            f"{walls['cluster']:.2f} s against {walls['jobs2']:.2f} s, {ratio:.2f}×",
            "-",
            "≤ 1.5×",
            ratio <= 1.5,
            "-",
            None,
        ),
    ]


def interleaved_walls(commands, repeats):
    """Median wall time of each of ``commands`` ({name: (argv, env or None, cwd or None)}), run
    one after another ``repeats`` times, interleaved so that every side sees the same hour."""
    times = {name: [] for name in commands}
    for _ in range(repeats):
        for name, (args, env, cwd) in commands.items():
            t0 = time.perf_counter()
            subprocess.run(args, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, cwd=cwd)
            times[name].append(time.perf_counter() - t0)
    return {name: statistics.median(v) for name, v in times.items()}


def issue_table(spec, results, opts):
    """7. The issue "Performance"'s table: each row measured here (median of TARGET_REPEATS
    at least), beside its target, and beside the same row of ISSUE_CODE (the code the issue
    measured) run interleaved with it. Returns the rows: (what, measured text, the issue's
    code's text, target text, met, scaled target text, met scaled)."""
    n_core = 20_000 if opts.quick else 100_000
    n_big = 100_000 if opts.quick else 1_000_000
    reps = 3 if opts.quick else TARGET_REPEATS
    print(
        f"7. the performance issue's table: medians of {reps}, {results['cores']} cores, measured side by side here,"
        f" beside the code the issue measured ({ISSUE_CODE[:7]})"
    )
    results["n_core"] = n_core
    names = ("ideal", "mean+1")
    with tempfile.TemporaryDirectory() as tmp:
        # the earlier issue's code is no longer run beside this code: its comparison was that
        # issue's, and the house's targets (the issue "The house") are absolute
        tree, why = None, "the targets are absolute"
        if tree is None:
            print(f"   (the issue's code is not run: {why})")
        old_env = None if tree is None else dict(os.environ, PYTHONPATH=str(tree), DIESELZ_BENCH_TREE=str(tree))
        # The core rows: each run in a fresh process (``--core-probe``), so that the heap this
        # process grew in sections 1-6 (python-control, scipy, 65,536-point chunks) does not weigh
        # on them (it did: 9.1 against 7.3 us a point, measured), with glibc's default malloc as a
        # Python caller of the library has it, and, interleaved with those, with the sweep
        # command's setting (dieselz/_alloc.py: process-wide and for good, hence a process a run),
        # and the issue's code's ideal core.
        probe = {(name, malloc): [] for name in names for malloc in ("default", "keep")}
        if tree is not None:
            probe["ideal", "issue"] = []
        for _ in range(reps):
            for name, malloc in probe:
                out = subprocess.run(
                    [
                        sys.executable,
                        __file__,
                        "--core-probe",
                        name,
                        "default" if malloc == "issue" else malloc,
                        str(n_core),
                    ],
                    check=True,
                    capture_output=True,
                    text=True,
                    env=old_env if malloc == "issue" else None,
                ).stdout
                probe[name, malloc].append(float(out))
        results["malloc"] = {k: 1e6 * statistics.median(v) / n_core for k, v in probe.items()}
        core = {name: results["malloc"][name, "default"] for name in names}
        old = {"ideal": results["malloc"].get(("ideal", "issue"))}
        print(
            f"   the core, {n_core:,} points in a fresh process a run, with the sweep command's malloc setting: "
            + ", ".join(f"{name} {results['malloc'][name, 'keep']:.1f} us/point" for name in names)
        )
        out = os.path.join(tmp, "big.csv")
        period = ["--period", f"{PERIOD[0]}:{PERIOD[1]}:{n_big}", "--format", "csv", "--output", out, "--quiet"]
        commands = {"sweep": ([str(DIESELZ), "sweep", str(SPEC)] + period, None, None)}
        design = [str(SPEC), "--out", os.path.join(tmp, "d")]
        commands["design"] = ([str(DIESELZ), "design"] + design, None, None)
        commands["no-plots"] = ([str(DIESELZ), "design"] + design + ["--no-plots"], None, None)
        if tree is not None:
            for name, (args, _env, _cwd) in list(commands.items()):
                commands[name, "issue"] = ([sys.executable, "-c", ISSUE_CLI] + args[1:], old_env, str(tree))
        walls = interleaved_walls(commands, reps)
        old.update({name: walls.get((name, "issue")) for name in ("sweep", "design", "no-plots")})
    # how much slower than in the issue's figures its code runs now: the hour's speed, per row
    # --quick: a tenth of the sweep (its start-up is then a larger share: the factor printed for
    # it is not the machine's speed, and its row is held to a stricter ratio)
    now = dict(ISSUE_NOW, sweep=ISSUE_NOW["sweep"] * n_big / 1_000_000)
    speed = {name: (None if old.get(name) is None else old[name] / now[name]) for name in now}
    speed["mean+1"] = speed["ideal"]
    pc = results["pyctl_s_per_point"] * n_big
    rows = []

    def row(what, got_text, key, got, target, unit, fmt, extra_ok=True, extra_text=""):
        old_text = (
            "(no such loop)"
            if key == "mean+1"
            else "not run"
            if old.get(key) is None
            else f"{fmt.format(old[key])} {unit}"
        )
        met = got <= target and extra_ok
        if speed[key] is None:
            scaled_text, met_scaled = "not run", None
        else:
            scaled = target * speed[key]
            scaled_text = f"≤ {fmt.format(scaled)} {unit}{extra_text} (× {speed[key]:.2f})"
            met_scaled = got <= scaled and extra_ok
        rows.append(
            (what, got_text, old_text, f"≤ {fmt.format(target)} {unit}{extra_text}", met, scaled_text, met_scaled)
        )

    row(
        f"`design_points`, ideal 5RTA58, {n_core:,} points in-process",
        f"{core['ideal']:.1f} µs/point ({1e6 / core['ideal']:,.0f} points/s)",
        "ideal",
        core["ideal"],
        8.0,
        "µs",
        "{:.1f}",
    )
    row(
        "the same on a mean-measurement + one-firing-delay loop",
        f"{core['mean+1']:.1f} µs/point ({1e6 / core['mean+1']:,.0f} points/s)",
        "mean+1",
        core["mean+1"],
        20.0,
        "µs",
        "{:.1f}",
    )
    med = walls["sweep"]
    row(
        f"`dieselz sweep ... --period 0.02:0.6:{n_big:,}` `--format csv --output FILE`, whole process",
        f"{med:.1f} s ({pc / med:,.0f}× the python-control loop's {results['pyctl_s_per_point'] * 1e3:.1f} ms"
        f" per point in this run)",
        "sweep",
        med,
        6.0 * n_big / 1_000_000,
        "s",
        "{:.1f}",
        extra_ok=pc / med >= 1000.0,
        extra_text=", ≥ 1,000×",
    )
    row(
        "`dieselz design engines/5rta58.toml` with its four PNGs, whole process",
        f"{walls['design']:.2f} s",
        "design",
        walls["design"],
        1.5,
        "s",
        "{:.2f}",
    )
    row(
        "`dieselz design engines/5rta58.toml` `--no-plots`, whole process",
        f"{walls['no-plots']:.2f} s",
        "no-plots",
        walls["no-plots"],
        0.25,
        "s",
        "{:.2f}",
    )
    check_cpu = process_cpu([str(DIESELZ), "check", str(GENSET), "--rule", "iacs-m3.2", "--no-plots", "--out"], reps)
    warm = check_cpu_in_process(reps)
    results["check_cpu_s"], results["check_warm_cpu_s"] = check_cpu, warm
    rows.append(
        (
            "`dieselz check engines/w6l20-genset.toml --rule iacs-m3.2 --no-plots` (the air path, four events,"
            " 45 s of engine time), CPU of the whole process",
            f"{check_cpu:.2f} s CPU ({warm:.2f} s in a warm process: `run_check` again)",
            "-",
            "≤ 1 s CPU",
            check_cpu <= 1.0,
            "-",
            None,
        )
    )
    width = max(len(r[0]) for r in rows)
    for what, got, old_text, target, met, scaled, met_scaled in rows:
        print(
            f"   {what:<{width}}  {got:<60} issue's code {old_text:<16} target {target:<18} "
            f"{'met' if met else 'NOT MET':<8} scaled {scaled:<28} "
            f"{'-' if met_scaled is None else 'met' if met_scaled else 'NOT MET'}"
        )
    return rows


DOCS_PAGE = ROOT / "docs" / "performance.md"
DOCS_BEGIN = "<!-- make bench --docs: begin -->"
DOCS_END = "<!-- make bench --docs: end -->"


def _commit() -> str:
    """The short hash of the checked-out commit, with '+' if the tree has changes ('' outside git)."""
    try:
        head = subprocess.run(
            ["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"], capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(ROOT), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return ""
    return head + ("+" if dirty else "")


def write_docs(rows, results):
    """Replace docs/performance.md's text between DOCS_BEGIN and DOCS_END by this run's figures,
    each beside its target (the comparison with ISSUE_CODE stays on stdout)."""
    text = DOCS_PAGE.read_text(encoding="utf-8")
    head, sep, rest = text.partition(DOCS_BEGIN)
    _, sep2, tail = rest.partition(DOCS_END)
    if not sep or not sep2:
        raise SystemExit(f"{DOCS_PAGE}: the markers {DOCS_BEGIN!r} and {DOCS_END!r} are missing")
    commit = _commit()
    lines = [
        "",
        f"Measured by `make bench`{f' at commit {commit}' if commit else ''} on a {results['cores']}-core "
        f"machine: medians of {TARGET_REPEATS} or more, all sides in one run, interleaved.",
        "",
        "| | measured | target | |",
        "|---|---|---|---|",
    ]
    lines += [
        f"| {what} | {got} | {target} | {'met' if met else 'not met'} |"
        for what, got, _old_text, target, met, _scaled, _met_scaled in rows
    ]
    lines += ["", "| loop | points | dieselz | python-control loop | ratio |", "|---|---|---|---|---|"]
    for name, n, rate_dz, rate_pc in results["throughput"]:
        lines.append(
            f"| {name} | {n:,} | {rate_dz:,.0f} points/s ({1e6 / rate_dz:.1f} µs per point) | "
            f"{rate_pc:,.0f} points/s | {rate_dz / rate_pc:,.0f}× |"
        )
    rd, rf = results["fixed"]
    big, rss, wall = results["rss"]
    cores = results["cores"]
    lines += [
        "",
        f"- One governor held fixed (`--fixed`) over `--load 0.25:1.0:10000` against the same sweep "
        f"redesigned at every point: {rf:,.0f} against {rd:,.0f} points/s, {rf / rd:.2f}×.",
        f"- A 200,000-point CSV sweep, whole process: {results['jobs1']:.2f} s with `--jobs 1`, "
        f"{results[f'jobs{cores}']:.2f} s with `--jobs {cores}`"
        + (" (byte-identical files)." if results["jobs_same"] else " (the files DIFFER)."),
        f"- The {big:,}-point sweep streamed as CSV: peak RSS {rss:.0f} MiB, {wall:.1f} s.",
        f"- The core rows of the first table are {results['n_core']:,} points in a fresh process a run, "
        "with glibc's default malloc; interleaved with them, with the `sweep` command's setting "
        "(`dieselz/_alloc.py`): "
        + ", ".join(f"{name} {results['malloc'][name, 'keep']:.1f} µs/point" for name in ("ideal", "mean+1"))
        + ".",
        "",
    ]
    DOCS_PAGE.write_text(head + DOCS_BEGIN + "\n".join(lines) + DOCS_END + tail, encoding="utf-8")
    print(f"   {DOCS_PAGE} rewritten")


def core_probe(name, malloc, n):
    """``--core-probe``: print the seconds of one pass of the core over ``n`` points of the
    ``name`` loop ("ideal" or "mean+1"), after a warm-up, with glibc's default malloc or
    (``malloc`` "keep") the sweep command's setting."""
    if malloc == "keep":
        from dieselz._alloc import keep_freed_memory

        keep_freed_memory()
    tree = os.environ.get("DIESELZ_BENCH_TREE")
    if tree:  # the issue's code: make sure it is what runs
        import dieselz

        assert Path(dieselz.__file__).resolve().is_relative_to(Path(tree).resolve()), dieselz.__file__
    spec = load_spec(SPEC)
    spec = spec if name == "ideal" else real_loop(spec)
    dieselz_core(spec, 100)()
    print(median_time(dieselz_core(spec, n), 1))


def main():
    if len(sys.argv) == 5 and sys.argv[1] == "--core-probe":
        return core_probe(sys.argv[2], sys.argv[3], int(sys.argv[4]))
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="fewer repeats, and 100,000 points instead of 1,000,000")
    parser.add_argument(
        "--docs",
        "--readme",
        dest="docs",
        action="store_true",
        help="also write the measured figures into docs/performance.md",
    )
    parser.add_argument(
        "--sample", type=int, default=100, help="points of each sweep timed with python-control (default 100)"
    )
    opts = parser.parse_args()
    repeats = 3 if opts.quick else 7
    results = {"cores": sw.available_cores()}
    pc_repeats = 1 if opts.quick else 3
    big = 100_000 if opts.quick else 1_000_000
    spec = load_spec(SPEC)

    import control
    import scipy

    print(f"dieselz sweep benchmark: {spec.engine.name}, period {PERIOD[0]}..{PERIOD[1]} s, damping {DAMPING}")
    print(
        f"python {platform.python_version()}, numpy {np.__version__}, scipy {scipy.__version__}, "
        f"control {control.__version__}, {os.cpu_count()} CPUs, chunk {sw.CHUNK_POINTS} points"
    )
    print()

    # Warm both up (imports, caches) before timing.
    dieselz_core(spec, 100)()
    dieselz_core(real_loop(spec), 100)()
    pycontrol_loop(spec, 10, 10)[0]()

    print(
        f"1. throughput, all columns; median of {repeats * pc_repeats} (dieselz) / {pc_repeats} (python-control) "
        "runs, interleaved"
    )
    print(f"   python-control is timed on {opts.sample} evenly spaced points of each sweep, per point")
    print("   (the python-control loop designs the ideal loop on both lines: it has no mean-speed measurement)")
    print(
        f"   {'loop':>14} {'points':>8} {'dieselz s':>10} {'dieselz pts/s':>14} {'pyctl pts':>9} {'pyctl s':>8} "
        f"{'pyctl pts/s':>12} {'ratio':>8}"
    )
    loops = (("ideal", spec), ("mean+1 delay", real_loop(spec)))
    per_point = {}
    throughput = []
    for n in (100, 1_000, 10_000):
        run_pc, n_pc = pycontrol_loop(spec, n, opts.sample)
        runs = [dieselz_core(s, n) for _, s in loops]
        # Interleaved, so that all see the same load on a shared machine.
        dz, pc = [[] for _ in loops], []
        for _ in range(pc_repeats):
            for i, run_dz in enumerate(runs):
                dz[i] += [median_time(run_dz, 1) for _ in range(repeats)]
            pc.append(median_time(run_pc, 1))
        t_pc = statistics.median(pc)
        rate_pc = n_pc / t_pc
        for (name, _), times in zip(loops, dz):
            t_dz = statistics.median(times)
            per_point[name] = 1e6 * t_dz / n
            rate_dz = n / t_dz
            throughput.append((name, n, rate_dz, rate_pc))
            print(
                f"   {name:>14} {n:>8} {t_dz:>10.4f} {rate_dz:>14,.0f} {n_pc:>9} {t_pc:>8.3f} {rate_pc:>12,.1f} "
                f"{rate_dz / rate_pc:>7,.0f}x"
            )
    results["pyctl_s_per_point"] = t_pc / n_pc
    results["throughput"] = throughput
    print(
        f"   (python-control per point: {1e3 * t_pc / n_pc:.2f} ms; dieselz per point at 10,000: "
        + ", ".join(f"{name} {us:.1f} us" for name, us in per_point.items())
        + ")"
    )
    stages = {}
    for T in np.linspace(PERIOD[0], PERIOD[1], opts.sample):
        pycontrol_point(*_model_of(spec), float(T), DAMPING, timings=stages)
    total = sum(stages.values())
    print(
        "   python-control per point by stage: "
        + ", ".join(f"{k} {1e3 * v / opts.sample:.2f} ms" for k, v in stages.items())
        + f" (sum {1e3 * total / opts.sample:.2f} ms)"
    )
    print()

    print(f"2. chunk size (dieselz core, 65,536 points, median of {repeats})")
    import dieselz.pipeline as pipeline

    for chunk in (1024, 2048, 4096, 8192, 16384):
        sweep = sw.Sweep.from_options([spec], period=f"{PERIOD[0]}:{PERIOD[1]}:65536")
        pipeline.CHUNK_POINTS = chunk  # design_points would split a longer chunk itself
        try:
            t = median_time(lambda: [None for _ in sweep.chunks(chunk)], max(3, repeats // 2))
        finally:
            pipeline.CHUNK_POINTS = sw.CHUNK_POINTS
        print(f"   {chunk:>6} points/chunk: {65536 / t:>10,.0f} points/s")
    print()

    with tempfile.TemporaryDirectory() as tmp:
        out = os.path.join(tmp, "x.csv")
        cmd = [
            str(DIESELZ),
            "sweep",
            str(SPEC),
            "--period",
            f"{PERIOD[0]}:{PERIOD[1]}:10000",
            "--format",
            "csv",
            "--output",
            out,
        ]
        med, lo, hi = process_wall(cmd, repeats)
        print(
            f"3. whole process: dieselz sweep {SPEC.relative_to(ROOT)} --period 0.02:0.6:10000 --format csv --output FILE"
        )
        print(f"   wall time median {med:.3f} s over {repeats} runs (min {lo:.3f}, max {hi:.3f}); target < 1 s")
        start = time.perf_counter()
        subprocess.run([sys.executable, "-c", "import numpy, click, dieselz.cli"], check=True)
        print(f"   (of which Python start-up and imports alone: {time.perf_counter() - start:.3f} s)")
    print()

    from dieselz.fixed import HeldGovernor
    from dieselz.pipeline import design

    held = (HeldGovernor.from_design(design(spec)),)
    n_fixed = 10_000
    design_sweep = sw.Sweep.from_options([spec], load=f"0.25:1.0:{n_fixed}")
    fixed_sweep = sw.Sweep.from_options([spec], load=f"0.25:1.0:{n_fixed}", held=held)
    t_design, t_fixed = [], []
    for _ in range(repeats):  # interleaved: the same load on a shared machine
        t_design.append(median_time(lambda: [None for _ in design_sweep.chunks()], 1))
        t_fixed.append(median_time(lambda: [None for _ in fixed_sweep.chunks()], 1))
    rd, rf = n_fixed / statistics.median(t_design), n_fixed / statistics.median(t_fixed)
    print(f"4. governor held fixed: --load 0.25:1.0:{n_fixed:,}, dieselz core, median of {repeats}, interleaved")
    print(f"   redesigned at each point: {rd:>10,.0f} points/s")
    print(f"   held fixed (--fixed):     {rf:>10,.0f} points/s ({rf / rd:.2f}x the design sweep; target >= 1x)")
    results["fixed"] = (rd, rf)
    print()

    cores = sw.available_cores()
    with tempfile.TemporaryDirectory() as tmp:
        runs = 3 if not opts.quick else 1
        outs = {}
        print(f"5. worker processes, whole process, median of {runs}:")
        for jobs in (1, cores):
            out = os.path.join(tmp, f"j{jobs}.csv")
            outs[jobs] = out
            cmd = [
                str(DIESELZ),
                "sweep",
                str(SPEC),
                "--period",
                f"{PERIOD[0]}:{PERIOD[1]}:200000",
                "--format",
                "csv",
                "--output",
                out,
                "--quiet",
                "--jobs",
                str(jobs),
            ]
            med, lo, hi = process_wall(cmd, runs)
            print(f"   sweep --period ...:200000 --format csv, --jobs {jobs}: {med:.2f} s (min {lo:.2f}, max {hi:.2f})")
            results[f"jobs{jobs}"] = med
        same = Path(outs[1]).read_bytes() == Path(outs[cores]).read_bytes()
        print(f"   the two CSV files are {'byte-identical' if same else 'DIFFERENT'}")
        results["jobs_same"] = same
        for extra, what in (([], "with its four PNGs"), (["--no-plots"], "--no-plots")):
            cmd = [str(DIESELZ), "design", str(SPEC), "--out", os.path.join(tmp, "d")] + extra
            med, lo, hi = process_wall(cmd, max(5, runs))
            print(f"   design engines/5rta58.toml {what}: {med:.2f} s (min {lo:.2f}, max {hi:.2f})")
    print()

    cmd = [str(DIESELZ), "sweep", str(SPEC), "--period", f"{PERIOD[0]}:{PERIOD[1]}:{big}", "--format", "csv", "--quiet"]
    rss, wall = peak_rss_mib(cmd)
    print(f"6. memory: {big:,}-point sweep, CSV streamed to /dev/null")
    print(
        f"   peak RSS {rss:.1f} MiB (getrusage RUSAGE_CHILDREN ru_maxrss), wall {wall:.1f} s "
        f"({big / wall:,.0f} points/s end to end)"
    )
    results["rss"] = (big, rss, wall)
    print()
    rows = issue_table(spec, results, opts)
    rows += robust_rows(opts)
    if opts.docs:
        write_docs(rows, results)


if __name__ == "__main__":
    main()
