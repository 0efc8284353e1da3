"""dieselz export: the exported C governor, compiled with the system's C compiler, fed the
speeds and set-points of `dieselz simulate --trace`, returns the trace's racks.

The traces come from the nonlinear engine with the governor of dieselz.governor; the runs
drive the rack into both limits (a large set-point step, a load rejection), so that the
anti-windup is exercised.
"""

import csv
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from dieselz.cli import main

ROOT = Path(__file__).resolve().parents[1]
CC = shutil.which("cc") or shutil.which("gcc")
FLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic"]

DRIVER = r"""
#include <stdio.h>
#include <stdlib.h>
#include "dieselz_governor.h"

int main(int argc, char **argv)
{
    FILE *in = fopen(argv[1], "r");
    char line[512];
    dz_governor g;
    double rack0 = atof(argv[2]), rpm0 = atof(argv[3]);
    int first = 1;
    (void)argc;
    if (!in || !fgets(line, sizeof line, in)) return 2;           /* the header */
    dz_governor_init(&g, rpm0, rack0);
    while (fgets(line, sizeof line, in)) {
        int k;
        double t, measured, setpoint, rack;
        if (sscanf(line, "%d,%lf,%lf,%lf,%lf", &k, &t, &measured, &setpoint, &rack) != 5) return 3;
        if (first) { dz_governor_set_setpoint(&g, setpoint); first = 0; }
        printf("%.17g\n", dz_governor_step(&g, measured));
    }
    fclose(in);
    return 0;
}
"""


def run(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def compiled(tmp_path, spec):
    out = tmp_path / "gov"
    res = run("export", spec, "--lang", "c", "--out", out)
    assert res.exit_code == 0, res.output
    (out / "driver.c").write_text(DRIVER)
    exe = out / "replay"
    subprocess.run([CC, *FLAGS, "-o", str(exe), str(out / "dieselz_governor.c"), str(out / "driver.c")],
                   check=True, capture_output=True, text=True)
    return exe


@pytest.mark.skipif(CC is None, reason="no C compiler on this machine (CI has one)")
@pytest.mark.parametrize("spec", ["5rta58.toml", "w6l20-genset.toml", "man6l2131-genset.toml"])
def test_exported_c_reproduces_the_simulated_racks(tmp_path, spec):
    path = ROOT / "engines" / spec
    exe = compiled(tmp_path, path)
    params = json.loads(run("export", path, "--lang", "json").stdout)
    rpm0, rack0 = params["operating_speed_rpm"], params["operating_rack"]
    biggest = 0.0
    limits = set()
    # up into the rack limit, and a load rejection down to zero rack (with 4 % droop the speed
    # rises instead, so a near-total rejection)
    runs = (["--setpoint-step", 0.2 * rpm0], ["--load-step", -0.99])
    for i, args in enumerate(runs):
        trace = tmp_path / f"trace{i}.csv"
        res = run("simulate", path, *args, "--duration", "6", "--no-plots", "--out", tmp_path / "sim",
                  "--trace", trace)
        assert res.exit_code == 0, res.output
        with open(trace) as fh:
            rows = list(csv.DictReader(fh))
        want = np.array([float(r["rack"]) for r in rows])
        got = np.array([float(v) for v in subprocess.run(
            [str(exe), str(trace), repr(rack0), repr(rpm0)], check=True, capture_output=True,
            text=True).stdout.split()])
        assert got.size == want.size
        biggest = max(biggest, float(np.max(np.abs(got - want))))
        limits |= {v for v in (params["rack_min"], params["rack_max"]) if np.any(want == v)}
    assert biggest <= 1e-12, biggest
    assert limits == {params["rack_min"], params["rack_max"]}         # both limits, anti-windup exercised


def test_export_json_is_the_parameter_set_and_bad_input_is_exit_2(tmp_path):
    path = ROOT / "engines" / "5rta58.toml"
    p = json.loads(run("export", path, "--lang", "json").stdout)
    from dieselz.pipeline import design
    from dieselz.spec import load_spec
    d = design(load_spec(path))
    assert p["kind"] == "pi" and p["r"] == [float(v) for v in d.controller.r[0]]
    assert p["integral_gain"] == p["r0"] + p["r1"]
    out = run("design", path, "--no-plots", "--out", tmp_path / "d")
    assert out.exit_code == 0
    q = json.loads(run("export", tmp_path / "d" / "report.json", "--lang", "json").stdout)
    assert {k: v for k, v in q.items() if k != "spec"} == {k: v for k, v in p.items() if k != "spec"}
    (tmp_path / "bad.json").write_text("{}")
    bad = run("export", tmp_path / "bad.json", "--lang", "json")
    assert bad.exit_code == 2 and "not a dieselz report.json" in bad.stderr
    bad = run("export", path, "--lang", "fortran")
    assert bad.exit_code == 2


# --- Structured Text ----------------------------------------------------------------------


def st_to_python(text):
    """A small translation of the generated ST subset into Python: the constants, the state
    (zero-initialised) and the body, so that the FUNCTION_BLOCK can be run on a trace."""
    import re
    consts, arrays, body, section = {}, {}, [], None
    for raw in text.splitlines():
        line = re.sub(r"\(\*.*?\*\)", "", raw).strip()
        if not line or line.startswith("(*") or line.endswith("*)") and "(*" not in line:
            continue
        if line in ("VAR_INPUT", "VAR_OUTPUT", "VAR", "VAR CONSTANT", "END_VAR") or line.startswith("FUNCTION_BLOCK") \
                or line == "END_FUNCTION_BLOCK":
            section = line
            continue
        if section in ("VAR_INPUT", "VAR_OUTPUT"):        # set by the caller (the test)
            continue
        if section in ("VAR", "VAR CONSTANT"):
            name, rest = [x.strip() for x in line.rstrip(";").split(":", 1)]
            match = re.match(r"ARRAY\[0\.\.(\d+)\] OF LREAL(?: := \[(.*)\])?", rest)
            if match:
                arrays[name] = ([float(v) for v in match.group(2).split(",")] if match.group(2)
                                else [0.0] * (int(match.group(1)) + 1))
            elif ":=" in rest:
                consts[name] = float(rest.split(":=")[1])
            else:
                consts[name] = 0
            continue
        if section == "END_VAR":                           # after the declarations: the body
            body.append(line)
    py, depth = [], 0
    for line in body:
        m_for = re.match(r"FOR (\w+) := (-?\d+) TO (-?\d+)(?: BY (-?\d+))? DO$", line)
        if line.startswith("IF ") and line.endswith(" THEN"):
            cond = line[3:-5]
            py.append("    " * depth + f"if {cond}:")
            depth += 1
        elif line == "ELSE":
            py.append("    " * (depth - 1) + "else:")
        elif line in ("END_IF;", "END_FOR;"):
            depth -= 1
        elif m_for:
            var, lo, hi, by = m_for.groups()
            by = int(by or 1)
            py.append("    " * depth + f"for {var} in range({lo}, {int(hi) + (1 if by > 0 else -1)}, {by}):")
            depth += 1
        else:
            py.append("    " * depth + line.rstrip(";").replace(":=", "="))
    code = "\n".join(py)
    code = re.sub(r"\bAND\b", "and", re.sub(r"\bOR\b", "or", re.sub(r"\bNOT\b", "not", code)))
    return consts, arrays, compile(code, "dieselz_governor.st", "exec")


@pytest.mark.parametrize("spec", ["5rta58.toml", "w6l20-genset.toml", "man6l2131-genset.toml"])
def test_exported_structured_text_parses_and_runs_as_the_trace(tmp_path, spec):
    blark = pytest.importorskip("blark")
    path = ROOT / "engines" / spec
    res = run("export", path, "--lang", "st", "--out", tmp_path / "st")
    assert res.exit_code == 0, res.output
    text = (tmp_path / "st" / "dieselz_governor.st").read_text()
    parsed = blark.parse_source_code(text)
    assert parsed.exception is None, parsed.exception
    consts, arrays, code = st_to_python(text)
    params = json.loads(run("export", path, "--lang", "json").stdout)
    trace = tmp_path / "trace.csv"
    assert run("simulate", path, "--setpoint-step", 0.2 * params["operating_speed_rpm"], "--duration", "4",
               "--no-plots", "--out", tmp_path / "sim", "--trace", trace).exit_code == 0
    with open(trace) as fh:
        rows = list(csv.DictReader(fh))
    ns = dict(consts) | {k: list(v) for k, v in arrays.items()}
    ns.update(init=True, setpoint_rpm=float(rows[0]["setpoint_rpm"]), measured_rpm=0.0,
              rack0=params["operating_rack"], rack=0.0)
    ns["setpoint_rpm"] = params["operating_speed_rpm"]
    exec(code, {}, ns)
    ns["init"] = False
    ns["setpoint_rpm"] = float(rows[0]["setpoint_rpm"])
    got = []
    for r in rows:
        ns["measured_rpm"] = float(r["measured_speed_rpm"])
        exec(code, {}, ns)
        got.append(ns["rack"])
    want = np.array([float(r["rack"]) for r in rows])
    assert np.max(np.abs(np.array(got) - want)) <= 1e-12
    assert np.any(want == params["rack_max"])
