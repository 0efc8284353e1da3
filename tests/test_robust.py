"""dieselz robust: the pass probability of a case with a known answer, the worst sample
reproduced by `dieselz check`, the same bytes at any --jobs, the Wilson interval against the
score test it inverts, the distributions against their closed forms, and bad input."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from _cli import run
from conftest import capture_figures
from numpy.testing import assert_allclose
from scipy import stats

from dieselz import robust as R
from dieselz.fixed import held_design
from dieselz.governor.params import parameters
from dieselz.pipeline import design
from dieselz.rules.check import run_check
from dieselz.spec import load_spec

ROOT = Path(__file__).resolve().parent.parent
W6L20 = ROOT / "engines" / "w6l20-genset.toml"
RULE = "iacs-m3.2"


@pytest.fixture(scope="module")
def w6l20():
    return load_spec(W6L20)


# ------------------------------------------------------------------ the Wilson interval


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (17, 40), (39, 40), (1, 1)])
def test_wilson_interval_is_the_set_the_score_test_accepts(k, n):
    """Brute force: the p0 on a dense grid whose score test |k/n - p0| <= z sqrt(p0 (1 - p0)/n)
    accepts, z the two-sided 95 % normal quantile from scipy."""
    z = stats.norm.ppf(0.975)
    grid = np.linspace(0.0, 1.0, 1_000_001)
    accepted = grid[np.abs(k / n - grid) <= z * np.sqrt(grid * (1.0 - grid) / n)]
    lo, hi = R.wilson_interval(k, n)
    assert_allclose([lo, hi], [accepted.min(), accepted.max()], atol=2e-6)


# ------------------------------------------------------------------ the distributions


def test_distributions_against_their_closed_forms(w6l20):
    # lognormal: MU and SIGMA of ln x, so its median is exp(MU) and its 97.5 % point exp(MU + z SIGMA)
    v = R.parse_vary(w6l20, "engine.inertia_kgm2=lognormal:5.5:0.2")
    z = stats.norm.ppf(0.975)
    assert_allclose(v.values([0.5, 0.975]), [math.exp(5.5), math.exp(5.5 + 0.2 * z)], rtol=1e-12)
    # triangular 0:5:20: F(x) = x^2 / (20 * 5) up to the mode, so u = 0.25 is at x = 5
    t = R.parse_vary(w6l20, "model.injection_delay_deg=triangular:0:5:20")
    assert_allclose(t.values([0.25, 0.1]), [5.0, math.sqrt(0.1 * 100.0)], rtol=1e-12)
    # pct: uniform within +-P % of the spec's 294 kg m^2, "+-" and "±" alike
    for text in ("pct:±50", "pct:+-50"):
        p = R.parse_vary(w6l20, f"engine.inertia_kgm2={text}")
        assert_allclose(p.values([0.0, 0.5, 1.0]), [147.0, 294.0, 441.0], rtol=1e-12)
    # the turbocharger's time constant the spec leaves out: airpath's default, 1 s
    tc = R.parse_vary(w6l20, "turbocharger.time_constant_s=pct:±30")
    assert tc.args == pytest.approx((0.7, 1.3))


def test_the_cli_names_the_librarys_samplers_and_defaults():
    from dieselz.cli import robust_cmd

    assert robust_cmd.SAMPLERS == R.SAMPLERS
    assert (robust_cmd.DEFAULT_SAMPLER, robust_cmd.DEFAULT_SEED) == (R.DEFAULT_SAMPLER, R.DEFAULT_SEED)


def test_a_samples_values_depend_on_the_seed_and_its_index_only(w6l20):
    v = [
        R.parse_vary(w6l20, "engine.inertia_kgm2=pct:±50"),
        R.parse_vary(w6l20, "model.injection_delay_deg=uniform:0:20"),
    ]
    for sampler in R.SAMPLERS:
        a = R.plan(w6l20, [RULE], v, 8, sampler, seed=3).values
        assert np.array_equal(a, R.plan(w6l20, [RULE], v, 8, sampler, seed=3).values)
        assert not np.array_equal(a, R.plan(w6l20, [RULE], v, 8, sampler, seed=4).values)
        assert np.all((a[:, 0] >= 147.0) & (a[:, 0] <= 441.0)) and np.all((a[:, 1] >= 0) & (a[:, 1] <= 20))


# ------------------------------------------------------------------ the known answer


def _passes(spec, params, inertia):
    s = dataclasses.replace(spec, engine=dataclasses.replace(spec.engine, inertia_kgm2=inertia))
    return run_check(s, [RULE], design=held_design(s, params)).passed


def test_the_pass_probability_of_one_key_across_the_boundary(w6l20):
    """The inertia uniform over 150-250 kg m^2 with the nominal governor held: the transient on
    load applied fails below a boundary J* found here by bisection with run_check, so the pass
    probability is (250 - J*)/100. It lies in the 95 % interval; and a Latin hypercube in one
    key puts exactly one point in each of the N strata, so the count differs from N F(J*) by
    less than 1."""
    params = parameters(design(w6l20))
    lo, hi = 150.0, 250.0
    assert not _passes(w6l20, params, lo) and _passes(w6l20, params, hi)
    while hi - lo > 1.0:
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if _passes(w6l20, params, mid) else (mid, hi)
    expected = (250.0 - 0.5 * (lo + hi)) / 100.0
    n = 12
    p = R.plan(w6l20, [RULE], [R.parse_vary(w6l20, "engine.inertia_kgm2=uniform:150:250")], n)
    rows, interrupted = R.run(p)
    s = R.summarise(p, rows, interrupted)
    assert not interrupted and s.done == n
    assert s.interval[0] <= expected <= s.interval[1]
    assert abs(s.passes - n * expected) < 1.0 + n * 0.5 / 100.0  # the bisection's +-0.5 kg m^2
    # the criterion that decides is the load acceptance's transient, falling with the inertia
    first = s.criteria[0]
    assert first.name.startswith("transient speed variation, load applied")
    assert first.correlations[0][0] == "engine.inertia_kgm2" and first.correlations[0][1] < -0.9


# ------------------------------------------------------------------ the CLI's run


ARGS = (
    W6L20,
    "--rule",
    RULE,
    "--vary",
    "engine.inertia_kgm2=pct:±50",
    "--vary",
    "turbocharger.time_constant_s=pct:±30",
    "--samples",
    8,
    "--no-plots",
    "-q",
)


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("robust")
    res = run("robust", *ARGS, "--jobs", 1, "--out", out, "--require", "pass_probability>=0")
    assert res.exit_code == 0, res.output
    return out, {p.name: p.read_bytes() for p in out.iterdir()}


def test_same_seed_same_bytes_at_one_and_two_jobs(cli_run):
    out, first = cli_run
    res = run("robust", *ARGS, "--jobs", 2, "--out", out, "--require", "pass_probability>=0")
    assert res.exit_code == 0, res.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first


def _check_measured(spec_path, out, governor_file=None) -> dict:
    """``dieselz check SPEC --rule RULE`` (with ``--controller governor_file`` where given):
    each criterion's measured value by name."""
    args = ("--controller", governor_file) if governor_file else ()
    res = run("check", spec_path, "--rule", RULE, *args, "--json", "--no-plots", "--out", out)
    assert res.exit_code in (0, 1), res.output
    return {x["name"]: x["measured"] for x in json.loads(res.stdout)["rules"][0]["criteria"]}


def test_the_worst_sample_through_check_gives_the_reported_value_exactly(cli_run, tmp_path):
    out, files = cli_run
    rep = json.loads(files["robust.json"])
    assert rep["samples"] == 8 and rep["partial"] is False and rep["seed"] == 1 and rep["sampler"] == "lhs"
    checked = {}
    for k, c in enumerate(rep["criteria"]):
        assert c["worst_spec"] is not None
        if c["worst_spec"] not in checked:
            checked[c["worst_spec"]] = _check_measured(c["worst_spec"], tmp_path / str(k), rep["governor_file"])
        assert checked[c["worst_spec"]][c["name"]] == c["worst_measured"]


def test_redesigned_the_worst_sample_through_check_at_its_own_design(cli_run, tmp_path):
    """--redesign: each sample's governor is the one designed at that sample's spec, so its
    worst sample through `dieselz check` without --controller (which designs at the spec it
    reads) gives the reported value exactly; and the governor is not the nominal one held,
    which the same samples' recovery times show."""
    out = tmp_path / "redesign"
    res = run("robust", *ARGS, "--redesign", "--out", out, "--require", "pass_probability>=0")
    assert res.exit_code == 0, res.output
    rep = json.loads((out / "robust.json").read_text())
    assert rep["governor"] == "redesigned per sample" and rep["governor_file"] is None
    assert not (out / "governor.json").exists()
    for k, c in enumerate(rep["criteria"]):
        assert _check_measured(c["worst_spec"], tmp_path / str(k))[c["name"]] == c["worst_measured"]
    held = {c["name"]: c["quantiles"] for c in json.loads(cli_run[1]["robust.json"])["criteria"]}
    recovery = [c for c in rep["criteria"] if c["name"].startswith("recovery")]
    assert recovery and all(c["quantiles"] != held[c["name"]] for c in recovery)


def test_what_the_model_makes_optimistic_comes_first(cli_run, tmp_path):
    """The check's warnings on its model (here: the air path's load steps are optimistic) lead
    robust.md, are in robust.json and on the terminal, as check's lead check.md; and a spec
    without [turbocharger] says that its air path is not modelled."""
    out, files = cli_run
    rep = json.loads(files["robust.json"])
    assert rep["warnings"] and "optimistic" in rep["warnings"][0]
    md = files["robust.md"].decode()
    assert md.index(rep["warnings"][0]) < md.index("Every criterion of every rule passes")
    bare = tmp_path / "bare.toml"
    text = W6L20.read_text()
    bare.write_text(text[: text.index("[turbocharger]")])  # the air path is the spec's last table
    res = run(
        "robust", bare, "--rule", RULE, "--vary", "engine.inertia_kgm2=pct:±50", "--samples", 2, "-q",
        "--no-plots", "--out", tmp_path / "o",
    )  # fmt: skip
    assert res.exit_code == 0, res.output
    out = res.output  # stdout and stderr together: the note before the verdict
    assert 0 <= out.index("note: The air path is not modelled") < out.index("pass probability")


def test_require_fails_with_exit_1_after_writing(tmp_path):
    res = run(
        "robust", *ARGS[:-4], "--samples", 1, "--no-plots", "-q", "--out", tmp_path, "--require", "pass_probability>1"
    )
    assert res.exit_code == 1, res.output
    assert "pass_probability > 1" in res.output
    assert json.loads((tmp_path / "robust.json").read_text())["samples"] == 1


def test_ctrl_c_keeps_a_valid_partial_result(tmp_path, monkeypatch):
    calls = []
    evaluate = R.evaluate

    def interrupted_on_the_second_chunk(p, indices):
        calls.append(indices)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return evaluate(p, indices)

    monkeypatch.setattr(R, "evaluate", interrupted_on_the_second_chunk)
    res = run("robust", *ARGS, "--jobs", 1, "--out", tmp_path)
    assert res.exit_code == 130, res.output
    rep = json.loads((tmp_path / "robust.json").read_text())
    assert rep["partial"] is True and rep["samples"] == R.CHUNK_SAMPLES and rep["samples_planned"] == 8
    assert f"{R.CHUNK_SAMPLES} samples done of 8" in (tmp_path / "robust.md").read_text()


@pytest.mark.parametrize("jobs", [1, 2])
def test_a_bug_in_one_sample_keeps_the_others_and_names_it(tmp_path, monkeypatch, jobs):
    """A sample whose check raises what is not a DieselzError (here sample 5, the second of
    its chunk of four) stops the run with exit 3: the samples done stay a valid partial result,
    the report says why, and the sample's spec is written to reproduce the bug."""
    import dieselz.simulation as simulation

    batch = simulation.simulate_batch

    def a_bug_in_sample_5(engines):
        if any(spec.source == "sample 5" for spec, *_ in engines):
            raise ZeroDivisionError("a planted bug")
        return batch(engines)

    monkeypatch.setattr(simulation, "simulate_batch", a_bug_in_sample_5)
    res = run("robust", *ARGS, "--jobs", jobs, "--out", tmp_path, "--no-plots")
    assert res.exit_code == 3, res.output
    assert "sample 5: internal error (a bug): ZeroDivisionError: a planted bug" in res.stderr
    rep = json.loads((tmp_path / "robust.json").read_text())
    assert rep["partial"] is True and "sample 5" in rep["stopped"]
    # the first chunk (0-3, at two jobs running beside it: finished and kept) and sample 4
    assert rep["samples"] == 5 and rep["samples_planned"] == 8
    assert "the run stopped: sample 5" in (tmp_path / "robust.md").read_text()
    bug = (tmp_path / R.bug_file(5)).read_text()
    assert bug.startswith("# sample 5 of dieselz robust")


def test_a_bug_only_in_a_batch_is_not_kept_quiet(tmp_path, monkeypatch):
    """A batch that raises where each of its samples alone runs (a bug of the batching) stops
    the run with exit 3 naming the chunk, the chunks before it kept; its rows are not taken
    from the samples run alone."""
    import dieselz.simulation as simulation

    batch = simulation.simulate_batch

    def a_bug_in_the_second_batch(engines):
        if len(engines) > 1 and any(spec.source == "sample 4" for spec, *_ in engines):
            raise IndexError("a planted batching bug")
        return batch(engines)

    monkeypatch.setattr(simulation, "simulate_batch", a_bug_in_the_second_batch)
    res = run("robust", *ARGS, "--jobs", 1, "--out", tmp_path, "--no-plots")
    assert res.exit_code == 3, res.output
    assert "samples 4-7 in one batch (each alone runs): internal error (a bug): IndexError" in res.stderr
    rep = json.loads((tmp_path / "robust.json").read_text())
    assert rep["partial"] is True and rep["samples"] == R.CHUNK_SAMPLES


# ------------------------------------------------------------------ the figure


def test_the_figure_marks_each_limit_and_pass_probability(w6l20, monkeypatch):
    """Rows made up here (no simulation): criterion 0 passes in 3 of 4 samples."""
    import dieselz.plots.robust as plots

    v = [R.parse_vary(w6l20, "engine.inertia_kgm2=pct:±50")]
    p = R.plan(w6l20, [RULE], v, 4, "mc")
    n = len(p.criteria)
    rows = []
    for i, m in enumerate([4.0, 6.0, 8.0, 12.0]):
        measured = (m,) + (1.0,) * (n - 1)
        margin = tuple(10.0 - x for x in measured)
        rows.append(R.Row(i, measured, margin, tuple(x > 0 for x in margin)))
    s = R.summarise(p, rows, nominal=run_check(w6l20, [RULE]))
    assert s.criteria[0].pass_probability == 0.75 and s.criteria[0].worst_index == 3
    figs = capture_figures(monkeypatch, plots)
    plots.plot_robust(s, "unused.png")
    ax_hist, ax_scatter = figs[0].axes[:2]
    limit = [a for a in ax_hist.get_lines() if a.get_gid() == "limit:0"]
    assert limit and limit[0].get_xdata()[0] == 10.0
    assert "P(pass) = 0.75" in ax_hist.get_title()
    assert ax_hist.get_xlabel() == "measured (% of rated speed)"
    assert ax_scatter.get_xlabel() == "engine.inertia_kgm2 (kg m²)"


# ------------------------------------------------------------------ bad input


@pytest.mark.parametrize(
    "args,message",
    [
        (("--vary", "engine.foo=pct:±5"), "engine.foo: unknown spec key"),
        (("--vary", "engine.inertia_kgm2=beta:1:2"), "unknown distribution 'beta'"),
        (("--vary", "engine.inertia_kgm2=normal:294:50"), "support is unbounded below"),
        (("--vary", "turbocharger.time_constant_s=lognormal:0:0.3"), "support reaches 0"),
        (("--vary", "engine.inertia_kgm2=uniform:-10:300"), "must be > 0"),
        (("--vary", "engine.inertia_kgm2=uniform:a:300"), "LO must be a number"),
        (("--vary", "engine.inertia_kgm2=pct:50"), "expected pct:±P"),
        (("--vary", "engine.stroke=uniform:2:4"), "engine.stroke: must be one of 2, 4"),
        (("--vary", "engine.inertia_kgm2=pct:±5", "--samples", "0"), "--samples: must be >= 1"),
        (("--vary", "engine.inertia_kgm2"), "expected KEY=DIST"),
        ((), "--vary: give at least one"),
    ],
)
def test_bad_input_is_exit_2_before_any_sample(args, message, tmp_path):
    res = run("robust", W6L20, "--rule", RULE, *args, "--out", tmp_path / "o")
    assert res.exit_code == 2, res.output
    assert message in res.output and "Traceback" not in res.output
    assert not (tmp_path / "o").exists()


def test_a_vary_file(tmp_path, w6l20):
    f = tmp_path / "v.toml"
    f.write_text('[engine]\ninertia_kgm2 = "pct:±50"\n[model]\ninjection_delay_deg = "uniform:0:20"\n')
    vs = R.read_vary_file(w6l20, f)
    assert [v.key for v in vs] == ["engine.inertia_kgm2", "model.injection_delay_deg"]
    f.write_text('engine.inertia_kgm2 = "normal:294:50"\n')
    res = run("robust", W6L20, "--rule", RULE, "--vary-file", f, "--out", tmp_path / "o")
    assert res.exit_code == 2 and "unbounded below" in res.output


# ------------------------------------------------------------------ a Dask cluster


@pytest.fixture(scope="module")
def local_cluster():
    """A dask.distributed LocalCluster of two worker processes, one thread each."""
    distributed = pytest.importorskip("distributed")
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    yield cluster
    cluster.close()


def test_same_seed_same_bytes_on_a_local_cluster(cli_run, local_cluster):
    out, first = cli_run
    res = run(
        "robust",
        *ARGS,
        "--scheduler",
        local_cluster.scheduler_address,
        "--out",
        out,
        "--require",
        "pass_probability>=0",
    )
    assert res.exit_code == 0, res.output
    assert {p.name: p.read_bytes() for p in out.iterdir()} == first


def test_a_cluster_lost_mid_run_keeps_the_chunks_done(local_cluster, tmp_path, monkeypatch):
    """The scheduler lost after the first chunk (as_completed raising what a dropped connection
    raises): exit 2, and the chunk done is written as a partial result that says why."""
    import distributed

    real = distributed.as_completed

    def lost_after_one(futures):
        it = iter(real(futures))
        yield next(it)
        raise OSError("connection to the scheduler lost")

    monkeypatch.setattr(distributed, "as_completed", lost_after_one)
    res = run("robust", *ARGS, "--scheduler", local_cluster.scheduler_address, "--out", tmp_path, "--no-plots")
    assert res.exit_code == 2, res.output
    assert "the cluster at" in res.stderr and "connection to the scheduler lost" in res.stderr
    rep = json.loads((tmp_path / "robust.json").read_text())
    assert rep["partial"] is True and rep["samples"] >= 1 and "OSError" in rep["stopped"]
    assert not list(tmp_path.glob("bug-sample-*"))


def test_a_scheduler_that_does_not_answer_is_exit_2_before_any_sample(tmp_path, monkeypatch):
    pytest.importorskip("distributed")
    monkeypatch.setattr(R, "CONNECT_TIMEOUT_S", 1.0)
    res = run("robust", *ARGS[:-4], "--samples", 1, "-q", "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:9")
    assert res.exit_code == 2, res.output
    assert "--scheduler: 'tcp://127.0.0.1:9' did not answer within 1 s" in res.output
    assert not (tmp_path / "o").exists()


def test_a_scheduler_without_the_cluster_extra_says_how_to_install_it(tmp_path, monkeypatch):
    import sys

    monkeypatch.setitem(sys.modules, "distributed", None)  # import distributed raises ImportError
    res = run("robust", *ARGS[:-4], "--samples", 1, "-q", "--out", tmp_path / "o", "--scheduler", "tcp://127.0.0.1:9")
    assert res.exit_code == 2, res.output
    assert "pip install 'dieselz[cluster]'" in res.output and "--scheduler" in res.output


def test_a_chunk_of_samples_runs_in_one_batch_of_the_firing_loop(w6l20, monkeypatch):
    """evaluate runs every sample of a chunk in one call of the compiled loop (the batched
    engine), and each sample's figures are those of its own run_check (nothing crosses)."""
    import dieselz.simulation.run as run

    calls = []
    original = run.run_batch

    def counting(engines, *args, **kw):
        calls.append(len(engines))
        return original(engines, *args, **kw)

    monkeypatch.setattr(run, "run_batch", counting)
    params = parameters(design(w6l20))
    p = R.plan(w6l20, [RULE], [R.parse_vary(w6l20, "engine.inertia_kgm2=uniform:150:250")], 4)
    rows = R.evaluate(p, range(4))
    assert calls == [4]
    monkeypatch.setattr(run, "run_batch", original)
    for row in rows:
        s = load_spec(W6L20)
        s = dataclasses.replace(s, engine=dataclasses.replace(s.engine, inertia_kgm2=float(p.values[row.index, 0])))
        alone = run_check(s, [RULE], design=held_design(s, params))
        assert list(row.measured) == [float(k.measured) for r in alone.rules for k in r.criteria]


def test_a_worker_that_dies_mid_run_is_rerun_and_nothing_is_counted_twice(w6l20, local_cluster):
    """One of the two workers is killed (SIGKILL) as the first chunk comes back: its tasks run
    again elsewhere (the nanny restarts it), and every sample is there once, with the figures
    of a run in this process."""
    import os
    import signal

    import distributed

    p = R.plan(w6l20, [RULE], [R.parse_vary(w6l20, "engine.inertia_kgm2=uniform:150:250")], 16)
    with distributed.Client(local_cluster.scheduler_address) as client:
        victim = sorted(client.scheduler_info()["workers"])[0]
        pid = client.run(os.getpid, workers=[victim])[victim]
    killed = []

    def progress(done, total):
        if not killed:
            killed.append(done)
            os.kill(pid, signal.SIGKILL)

    rows, interrupted = R.run(p, progress=progress, scheduler=local_cluster.scheduler_address)
    assert killed and not interrupted
    assert [r.index for r in rows] == list(range(16))
    here, _ = R.run(p)
    assert [r.measured for r in rows] == [r.measured for r in here]


def test_jobs_and_a_scheduler_together_are_exit_2(tmp_path):
    res = run(
        "robust",
        *ARGS[:-4],
        "--samples",
        1,
        "-q",
        "--jobs",
        2,
        "--scheduler",
        "tcp://127.0.0.1:9",
        "--out",
        tmp_path / "o",
    )
    assert res.exit_code == 2 and "--jobs and --scheduler: give one" in res.output


def test_the_actuator_is_varied_where_the_spec_has_none(tmp_path):
    """[actuator] keys vary on a spec without one (the W6L20): each sample's spec then carries
    the [actuator] of its values, and its worst sample through check gives the reported value."""
    import tomllib

    args = ("--rule", RULE, "--vary", "actuator.time_constant_s=uniform:0.02:0.2")
    args += ("--vary", "actuator.rate_limit_per_s=uniform:2:10", "--samples", 3, "--no-plots", "-q")
    res = run("robust", W6L20, *args, "--out", tmp_path / "r")
    assert res.exit_code == 0, res.output
    rep = json.loads((tmp_path / "r" / "robust.json").read_text())
    c = next(c for c in rep["criteria"] if c["name"].startswith("recovery") and "applied" in c["name"])
    act = tomllib.loads(Path(c["worst_spec"]).read_text())["actuator"]
    assert 0.02 <= act["time_constant_s"] <= 0.2 and 2.0 <= act["rate_limit_per_s"] <= 10.0
    assert _check_measured(c["worst_spec"], tmp_path / "c", rep["governor_file"])[c["name"]] == c["worst_measured"]
    # pct has no value to go round where the spec has no [actuator]
    res = run("robust", W6L20, "--rule", RULE, "--vary", "actuator.time_constant_s=pct:±20", "--out", tmp_path / "p")
    assert res.exit_code == 2 and "actuator.time_constant_s" in res.stderr and not (tmp_path / "p").exists()
