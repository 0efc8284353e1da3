"""Engine specs: the paper's file, defaults, every class of problem, file handling, overrides.

Messages are checked in full: each names its dotted key (or CLI option) and the value as
written in the file, and every problem in a file is reported at once; hostile specs and a fuzz
test (tests/hostile/, below) through `dieselz validate` and `dieselz design`. The plausibility ranges
(issue 33: units nobody checked): each expected figure computed here by hand from the spec's
numbers, not read back from dieselz.
"""

from __future__ import annotations

import datetime
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest
from _cli import run
from click.testing import CliRunner
from conftest import DEEP
from hypothesis import event, example, given, settings
from hypothesis import strategies as st

from dieselz.cli import main
from dieselz.errors import SpecError
from dieselz.methods import REASONS
from dieselz.spec import MAX_SPEC_BYTES, DesignTarget, Model, Spec, load_spec, parse_spec

ENGINES_DIR = Path(__file__).resolve().parent.parent / "engines"
SPEC = ENGINES_DIR / "5rta58.toml"
# the paper's case as the paper has it (engines/5rta58.toml adds mechanical losses)
PAPER_FILE = Path(__file__).resolve().parent / "data" / "5rta58-paper.toml"
ENGINE_FILES = sorted(ENGINES_DIR.glob("*.toml"))

# The [engine] table of the paper's worked example, as raw TOML values.
PAPER_ENGINE = {
    "name": '"Sulzer 5RTA58"',
    "cylinders": "5",
    "stroke": "2",
    "rpm": "115.0",
    "power_kw": "5963.0",
    "fuel_rate_kg_s": "0.2958",
    "rack": "0.73",
    "inertia_kgm2": "68504.8",
}
REQUIRED_ENGINE_KEYS = tuple(PAPER_ENGINE)


def toml_text(engine=None, model=None, design=None, extra=""):
    """TOML text: [engine] is the paper's, updated by ``engine`` (raw TOML values, None drops a key);
    [model] and [design] are written only when given; ``extra`` is appended verbatim."""
    table = dict(PAPER_ENGINE)
    for key, value in (engine or {}).items():
        if value is None:
            table.pop(key, None)
        else:
            table[key] = value
    parts = ["[engine]"] + [f"{k} = {v}" for k, v in table.items()]
    for name, section in (("model", model), ("design", design)):
        if section is not None:
            parts += ["", f"[{name}]"] + [f"{k} = {v}" for k, v in section.items()]
    return "\n".join(parts) + "\n" + extra


def problems_of(text, source="test.toml"):
    with pytest.raises(SpecError) as info:
        parse_spec(text, source)
    assert info.value.source == source
    return info.value.problems


# --- the paper's file and defaults -------------------------------------------------------


def test_paper_file_parses_to_the_papers_values():
    # "Implementation and results": 115 rpm, 5.963 MW at 73 % part load, 0.2958 kg/s fuel,
    # 68504.8 kg m^2, 98 % transmission efficiency; 75 deg pressure build-up.
    spec = load_spec(PAPER_FILE)
    e = spec.engine
    assert (e.name, e.cylinders, e.stroke) == ("Sulzer 5RTA58", 5, 2)
    assert (e.rpm, e.power_kw, e.fuel_rate_kg_s, e.rack, e.inertia_kgm2) == (115.0, 5963.0, 0.2958, 0.73, 68504.8)
    assert e.rack_max == 1.0
    assert type(e.cylinders) is int and type(e.stroke) is int
    assert all(type(v) is float for v in (e.rpm, e.power_kw, e.fuel_rate_kg_s, e.rack, e.inertia_kgm2))
    assert spec.model == Model(transmission_efficiency=0.98, pressure_buildup_deg=75.0)
    assert spec.design == DesignTarget(damping_ratio=0.7, period_s=None)
    assert spec.source == str(PAPER_FILE)


def test_defaults_when_model_and_design_are_absent():
    spec = parse_spec(toml_text())
    assert spec.model.transmission_efficiency == 0.98
    assert spec.model.pressure_buildup_deg == 75.0
    assert spec.design.damping_ratio == 0.7
    assert spec.design.period_s is None
    assert spec.engine.rack_max == 1.0
    assert spec.source is None


def test_defaults_fill_in_keys_missing_from_present_sections():
    spec = parse_spec(toml_text(model={"pressure_buildup_deg": "60.0"}, design={"period_s": "0.1"}))
    assert spec.model == Model(transmission_efficiency=0.98, pressure_buildup_deg=60.0)
    assert spec.design == DesignTarget(damping_ratio=0.7, period_s=0.1)
    empty = parse_spec(toml_text(model={}, design={}))
    assert (empty.model, empty.design) == (Model(), DesignTarget())


def test_integers_are_accepted_for_real_quantities_and_stored_as_float():
    spec = parse_spec(toml_text(engine={"rpm": "115", "rack": "1", "rack_max": "1"}, design={"period_s": "1"}))
    assert spec.engine.rpm == 115.0 and type(spec.engine.rpm) is float
    assert spec.engine.rack == 1.0 and type(spec.engine.rack) is float
    assert type(spec.design.period_s) is float


@pytest.mark.parametrize(
    "edit",
    [
        {"engine": {"rack": "1.0"}},  # (0, 1] includes 1
        {"engine": {"rack_max": "0.73"}},  # rack_max == rack
        {"engine": {"cylinders": "1"}},
        {"engine": {"cylinders": "100"}},
        {"engine": {"stroke": "4"}},
        {"model": {"transmission_efficiency": "1.0"}},
        {"model": {"pressure_buildup_deg": "720.0"}},
        {"design": {"damping_ratio": "0.999"}},
        {"design": {"period_s": "1e-6"}},
    ],
)
def test_boundary_values_that_are_valid(edit):
    parse_spec(toml_text(**edit))


# --- one problem: its dotted key and the value as written --------------------------------

ONE_PROBLEM = [
    # out of range
    ({"engine": {"inertia_kgm2": "-3.0"}}, "engine.inertia_kgm2: must be > 0 (got -3.0)"),
    ({"engine": {"rpm": "0"}}, "engine.rpm: must be > 0 (got 0)"),
    ({"engine": {"rpm": "-115.0"}}, "engine.rpm: must be > 0 (got -115.0)"),
    ({"engine": {"power_kw": "0.0"}}, "engine.power_kw: must be > 0 (got 0.0)"),
    ({"engine": {"fuel_rate_kg_s": "-0.2958"}}, "engine.fuel_rate_kg_s: must be > 0 (got -0.2958)"),
    ({"engine": {"rack": "0"}}, "engine.rack: must be > 0 (got 0)"),
    ({"engine": {"rack": "-0.1"}}, "engine.rack: must be > 0 (got -0.1)"),
    ({"engine": {"rack": "1.01"}}, "engine.rack: must be <= 1 (got 1.01)"),
    ({"engine": {"rack_max": "1.5"}}, "engine.rack_max: must be <= 1 (got 1.5)"),
    ({"engine": {"rack_max": "0.5"}}, "engine.rack_max: must be >= engine.rack = 0.73 (got 0.5)"),
    ({"engine": {"cylinders": "0"}}, "engine.cylinders: must be >= 1 (got 0)"),
    ({"engine": {"cylinders": "101"}}, "engine.cylinders: must be <= 100 (got 101)"),
    ({"engine": {"stroke": "3"}}, "engine.stroke: must be one of 2, 4 (got 3)"),
    ({"engine": {"stroke": "0"}}, "engine.stroke: must be one of 2, 4 (got 0)"),
    ({"model": {"transmission_efficiency": "0"}}, "model.transmission_efficiency: must be > 0 (got 0)"),
    ({"model": {"transmission_efficiency": "1.2"}}, "model.transmission_efficiency: must be <= 1 (got 1.2)"),
    ({"model": {"pressure_buildup_deg": "0.0"}}, "model.pressure_buildup_deg: must be > 0 (got 0.0)"),
    ({"model": {"pressure_buildup_deg": "800"}}, "model.pressure_buildup_deg: must be <= 720 (got 800)"),
    ({"design": {"damping_ratio": "0"}}, "design.damping_ratio: must be > 0 (got 0)"),
    ({"design": {"damping_ratio": "1.0"}}, "design.damping_ratio: must be < 1 (got 1.0)"),
    ({"design": {"damping_ratio": "-0.7"}}, "design.damping_ratio: must be > 0 (got -0.7)"),
    ({"design": {"period_s": "0"}}, "design.period_s: must be > 0 (got 0)"),
    ({"design": {"period_s": "-0.1"}}, "design.period_s: must be > 0 (got -0.1)"),
    # not finite (TOML nan, inf)
    ({"engine": {"rpm": "nan"}}, "engine.rpm: must be finite (got nan)"),
    ({"engine": {"power_kw": "inf"}}, "engine.power_kw: must be finite (got inf)"),
    ({"engine": {"inertia_kgm2": "+inf"}}, "engine.inertia_kgm2: must be finite (got inf)"),
    ({"engine": {"rack": "-inf"}}, "engine.rack: must be finite (got -inf)"),
    ({"engine": {"fuel_rate_kg_s": "-nan"}}, "engine.fuel_rate_kg_s: must be finite (got nan)"),
    ({"model": {"transmission_efficiency": "nan"}}, "model.transmission_efficiency: must be finite (got nan)"),
    ({"design": {"damping_ratio": "nan"}}, "design.damping_ratio: must be finite (got nan)"),
    ({"design": {"period_s": "inf"}}, "design.period_s: must be finite (got inf)"),
    ({"engine": {"cylinders": "nan"}}, "engine.cylinders: must be an integer (got nan)"),
    # wrong types
    ({"engine": {"rpm": '"115"'}}, "engine.rpm: must be a number (got '115')"),
    ({"engine": {"rpm": "true"}}, "engine.rpm: must be a number (got true)"),
    ({"engine": {"rack": "false"}}, "engine.rack: must be a number (got false)"),
    ({"engine": {"rpm": "[115.0]"}}, "engine.rpm: must be a number (got [115.0])"),
    ({"engine": {"rpm": "1979-05-27"}}, "engine.rpm: must be a number (got 1979-05-27)"),
    ({"engine": {"cylinders": "5.0"}}, "engine.cylinders: must be an integer (got 5.0)"),
    ({"engine": {"cylinders": '"5"'}}, "engine.cylinders: must be an integer (got '5')"),
    ({"engine": {"cylinders": "true"}}, "engine.cylinders: must be an integer (got true)"),
    ({"engine": {"stroke": "2.0"}}, "engine.stroke: must be an integer (got 2.0)"),
    ({"engine": {"name": "5"}}, "engine.name: must be a non-empty string (got 5)"),
    ({"engine": {"name": '"  "'}}, "engine.name: must be a non-empty string (got '  ')"),
    ({"model": {"transmission_efficiency": '"98 %"'}}, "model.transmission_efficiency: must be a number (got '98 %')"),
    ({"design": {"damping_ratio": "true"}}, "design.damping_ratio: must be a number (got true)"),
    ({"design": {"period_s": '"0.1"'}}, "design.period_s: must be a number (got '0.1')"),
]


@pytest.mark.parametrize("edit, message", ONE_PROBLEM, ids=[m for _, m in ONE_PROBLEM])
def test_one_problem_names_its_key_and_the_value_found(edit, message):
    assert problems_of(toml_text(**edit)) == [message]


def test_an_integer_beyond_the_float_range_is_a_spec_error_not_a_crash():
    # TOML parsers do not bound integers; math.isfinite would raise OverflowError on this one.
    problems = problems_of(toml_text(engine={"power_kw": "1" + "0" * 400}))
    assert len(problems) == 1
    assert problems[0].startswith("engine.power_kw: must be finite (got 1000")


@pytest.mark.parametrize("key", REQUIRED_ENGINE_KEYS)
def test_missing_required_key(key):
    assert problems_of(toml_text(engine={key: None})) == [f"engine.{key}: missing required key"]


def test_missing_engine_section_is_one_problem():
    text = "[model]\ntransmission_efficiency = 0.98\n"
    assert problems_of(text) == ["engine: missing section [engine]"]
    assert problems_of("") == ["engine: missing section [engine]"]


def test_a_section_that_is_not_a_table():
    assert problems_of('engine = "Sulzer 5RTA58"\n') == ["engine: must be a table [engine] (got 'Sulzer 5RTA58')"]
    assert problems_of("design = 0.7\n" + toml_text()) == ["design: must be a table [design] (got 0.7)"]
    (problem,) = problems_of(toml_text() + "[[model]]\ntransmission_efficiency = 0.98\n")
    assert problem.startswith("model: must be a table [model] (got [")


# --- unknown keys and sections ------------------------------------------------------------


def test_unknown_key_in_engine_names_the_key_and_the_expected_ones():
    (problem,) = problems_of(toml_text(engine={"rmp": "115.0"}))
    assert problem.startswith("engine.rmp: unknown key (expected one of ")
    for key in REQUIRED_ENGINE_KEYS + ("rack_max",):
        assert key in problem


def test_a_misspelt_key_is_both_unknown_and_missing():
    problems = problems_of(toml_text(engine={"rpm": None, "rmp": "115.0"}))
    assert len(problems) == 2
    assert problems[0].startswith("engine.rmp: unknown key")
    assert problems[1] == "engine.rpm: missing required key"


@pytest.mark.parametrize("section, key", [("model", "efficiency"), ("design", "period"), ("design", "zeta")])
def test_unknown_key_in_optional_sections(section, key):
    (problem,) = problems_of(toml_text(**{section: {key: "0.5"}}))
    assert problem.startswith(f"{section}.{key}: unknown key (expected one of ")


def test_nested_table_is_an_unknown_key():
    (problem,) = problems_of(toml_text(extra="\n[engine.turbocharger]\ncount = 2\n"))
    assert problem.startswith("engine.turbocharger: unknown key")


def test_unknown_section():
    assert problems_of(toml_text(extra="\n[controller]\ngain = 0.04\n")) == [
        "controller: unknown section (expected one of engine, model, governor, design, limiter, turbocharger, actuator, check)"
    ]


def test_unknown_top_level_key_is_reported():
    (problem,) = problems_of("version = 1\n" + toml_text())
    assert problem.startswith("version: unknown section")


# --- all problems at once -----------------------------------------------------------------


def test_every_problem_in_a_file_is_reported_at_once():
    text = toml_text(
        engine={
            "cylinders": "5.5",
            "stroke": "3",
            "rpm": None,
            "rack": "1.2",
            "inertia_kgm2": "-3.0",
            "power_kw": "nan",
            "colour": '"red"',
        },
        model={"transmission_efficiency": "0"},
        design={"damping_ratio": "1.5", "period_s": '"fast"'},
        extra="\n[controller]\ngain = 1\n",
    )
    with pytest.raises(SpecError) as info:
        parse_spec(text, "ship.toml")
    expected = {
        "engine.cylinders: must be an integer (got 5.5)",
        "engine.stroke: must be one of 2, 4 (got 3)",
        "engine.rpm: missing required key",
        "engine.rack: must be <= 1 (got 1.2)",
        "engine.inertia_kgm2: must be > 0 (got -3.0)",
        "engine.power_kw: must be finite (got nan)",
        "model.transmission_efficiency: must be > 0 (got 0)",
        "design.damping_ratio: must be < 1 (got 1.5)",
        "design.period_s: must be a number (got 'fast')",
        "controller: unknown section (expected one of engine, model, governor, design, limiter, turbocharger, actuator, check)",
    }
    problems = info.value.problems
    unknown = [p for p in problems if p.startswith("engine.colour: unknown key")]
    assert len(unknown) == 1
    assert set(problems) - set(unknown) == expected
    assert len(problems) == len(expected) + 1
    message = str(info.value)
    assert message.startswith("ship.toml: ")
    assert all(p in message for p in problems)


def test_rack_max_is_only_compared_with_a_valid_rack():
    assert problems_of(toml_text(engine={"rack": "nan", "rack_max": "0.5"})) == [
        "engine.rack: must be finite (got nan)"
    ]


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_rack_accepted_exactly_on_the_half_open_unit_interval(x):
    # Python's repr of a float (nan, inf, -inf, 1e-05 ...) is also valid TOML.
    text = toml_text(engine={"rack": repr(x), "rack_max": "1.0"})
    if 0.0 < x <= 1.0:
        assert parse_spec(text).engine.rack == x
    else:
        (problem,) = problems_of(text)
        reason = "must be finite" if not math.isfinite(x) else "must be > 0" if x <= 0 else "must be <= 1"
        assert problem == f"engine.rack: {reason} (got {x})"


# --- TOML syntax ---------------------------------------------------------------------------


def test_syntax_error_reports_line_and_column():
    text = '[engine]\nname = "Sulzer 5RTA58"\nrpm 115.0\n'
    assert problems_of(text, "bad.toml") == [
        "TOML syntax error: Expected '=' after a key in a key/value pair (at line 3, column 5)"
    ]


def test_syntax_error_message_carries_the_source():
    with pytest.raises(SpecError) as info:
        parse_spec("[engine\n", "bad.toml")
    assert str(info.value).startswith("bad.toml: TOML syntax error: ")
    assert "line 1" in str(info.value)


def test_duplicate_key_is_reported_with_its_line():
    text = toml_text() + "rpm = 120.0\n"
    line = text.splitlines().index("rpm = 120.0") + 1
    (problem,) = problems_of(text)
    assert problem.startswith("TOML syntax error: Cannot overwrite a value")
    assert f"line {line}," in problem


def test_duplicate_section_is_reported_with_its_line():
    text = toml_text(design={"damping_ratio": "0.7"}) + "\n[design]\nperiod_s = 0.1\n"
    line = text.splitlines().index("[design]", text.splitlines().index("[design]") + 1) + 1
    (problem,) = problems_of(text)
    assert problem.startswith("TOML syntax error: Cannot declare ('design',) twice")
    assert f"line {line}," in problem


# --- files ----------------------------------------------------------------------------------


def _load_problems(path):
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert info.value.source == os.fspath(path)
    return info.value.problems


def test_load_accepts_str_and_path(tmp_path):
    path = tmp_path / "paper.toml"
    path.write_text(PAPER_FILE.read_text(encoding="utf-8"), encoding="utf-8")
    assert load_spec(path) == load_spec(str(path))
    assert load_spec(path).engine == load_spec(PAPER_FILE).engine


def test_missing_path(tmp_path):
    assert _load_problems(tmp_path / "nope.toml") == ["no such file"]


def test_a_directory(tmp_path):
    assert _load_problems(tmp_path) == ["is a directory, not a spec file"]


def test_non_utf8_bytes_report_byte_and_line(tmp_path):
    raw = toml_text(engine={"name": '"Caf\xe9"'}).encode("latin-1")
    path = tmp_path / "latin1.toml"
    path.write_bytes(raw)
    offset = raw.index(b"\xe9")
    assert raw[:offset].count(b"\n") + 1 == 2
    assert _load_problems(path) == [f"not valid UTF-8 (byte {offset}, line 2)"]


def test_utf8_names_are_fine(tmp_path):
    path = tmp_path / "utf8.toml"
    path.write_text(toml_text(engine={"name": '"Wärtsilä 6L32"'}), encoding="utf-8")
    assert load_spec(path).engine.name == "Wärtsilä 6L32"


def _padded(size):
    """A valid spec of exactly ``size`` bytes (padded with a comment)."""
    head = toml_text().encode("utf-8") + b"#"
    return head + b"x" * (size - len(head) - 1) + b"\n"


def test_file_at_the_size_limit_loads_and_one_byte_more_does_not(tmp_path):
    ok, big = tmp_path / "ok.toml", tmp_path / "big.toml"
    ok.write_bytes(_padded(MAX_SPEC_BYTES))
    big.write_bytes(_padded(MAX_SPEC_BYTES + 1))
    assert os.path.getsize(ok) == MAX_SPEC_BYTES and os.path.getsize(big) == MAX_SPEC_BYTES + 1
    assert load_spec(ok).engine.name == "Sulzer 5RTA58"
    assert _load_problems(big) == [f"file is larger than {MAX_SPEC_BYTES} bytes; not an engine spec"]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0, reason="root reads any file")
def test_unreadable_file(tmp_path):
    path = tmp_path / "secret.toml"
    path.write_text(toml_text(), encoding="utf-8")
    path.chmod(0)
    try:
        (problem,) = _load_problems(path)
        assert problem.startswith("cannot read: ")
    finally:
        path.chmod(0o600)


def test_problems_from_a_file_name_the_file(tmp_path):
    path = tmp_path / "bad.toml"
    path.write_text(toml_text(engine={"inertia_kgm2": "-3.0"}), encoding="utf-8")
    with pytest.raises(SpecError) as info:
        load_spec(path)
    assert str(info.value) == f"{path}: engine.inertia_kgm2: must be > 0 (got -3.0)"


# --- CLI overrides --------------------------------------------------------------------------


def test_overrides_replace_only_what_is_given():
    spec = load_spec(PAPER_FILE)
    both = spec.with_overrides(period_s=0.1, damping_ratio=0.5)
    assert both.design == DesignTarget(damping_ratio=0.5, period_s=0.1)
    assert both.engine == spec.engine and both.model == spec.model and both.source == spec.source
    assert spec.with_overrides(period_s=1).design == DesignTarget(damping_ratio=0.7, period_s=1.0)
    assert spec.with_overrides(damping_ratio=0.6).design == DesignTarget(damping_ratio=0.6, period_s=None)
    assert spec.with_overrides() == spec
    assert spec.design == DesignTarget()  # the original is untouched


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"period_s": 0.0}, "design.period_s: must be > 0 (got 0.0)"),
        ({"period_s": -0.1}, "design.period_s: must be > 0 (got -0.1)"),
        ({"period_s": math.nan}, "design.period_s: must be finite (got nan)"),
        ({"period_s": math.inf}, "design.period_s: must be finite (got inf)"),
        ({"period_s": "abc"}, "design.period_s: must be a number (got 'abc')"),
        ({"period_s": True}, "design.period_s: must be a number (got true)"),
        ({"damping_ratio": 0.0}, "design.damping_ratio: must be > 0 (got 0.0)"),
        ({"damping_ratio": 1.0}, "design.damping_ratio: must be < 1 (got 1.0)"),
        ({"damping_ratio": 1.5}, "design.damping_ratio: must be < 1 (got 1.5)"),
        ({"damping_ratio": math.nan}, "design.damping_ratio: must be finite (got nan)"),
        ({"damping_ratio": [0.7]}, "design.damping_ratio: must be a number (got [0.7])"),
    ],
)
def test_invalid_override_names_the_option(kwargs, message):
    """The library names the spec key (the CLI names its options: tests/test_cli.py)."""
    spec = load_spec(PAPER_FILE)
    with pytest.raises(SpecError) as info:
        spec.with_overrides(**kwargs)
    assert info.value.problems == [message]
    assert info.value.source == str(PAPER_FILE)
    with pytest.raises(SpecError) as info:
        spec.with_overrides(**kwargs, names={"period_s": "--period", "damping_ratio": "--damping"})
    option = {"design.period_s": "--period", "design.damping_ratio": "--damping"}[message.split(":")[0]]
    assert info.value.problems == [option + message[message.index(":") :]]


def test_both_invalid_overrides_are_reported():
    with pytest.raises(SpecError) as info:
        load_spec(PAPER_FILE).with_overrides(period_s=-1.0, damping_ratio=2.0)
    assert info.value.problems == [
        "design.period_s: must be > 0 (got -1.0)",
        "design.damping_ratio: must be < 1 (got 2.0)",
    ]


# --- the shipped engines --------------------------------------------------------------------


def test_the_paper_engine_and_at_least_four_more_are_shipped():
    assert ENGINES_DIR / "5rta58.toml" in ENGINE_FILES  # the paper's engine (with its losses)
    assert len(ENGINE_FILES) >= 5
    strokes = [load_spec(p).engine.stroke for p in ENGINE_FILES]
    assert strokes.count(2) >= 2 and strokes.count(4) >= 2


@pytest.mark.parametrize("path", ENGINE_FILES, ids=[p.name for p in ENGINE_FILES])
def test_shipped_engine_loads_and_designs(path):
    from dieselz.pipeline import design

    spec = load_spec(path)
    assert isinstance(spec, Spec)
    e = spec.engine
    # The figures are of a real engine: specific fuel consumption and inertia constant
    # H = J omega^2 / (2 P) in the ranges of real marine propulsion plants.
    sfoc_g_kwh = e.fuel_rate_kg_s * 3.6e6 / e.power_kw
    omega = e.rpm * 2.0 * math.pi / 60.0
    inertia_constant_s = e.inertia_kgm2 * omega**2 / (2.0 * e.power_kw * 1e3)
    assert 150.0 <= sfoc_g_kwh <= 250.0
    assert 0.2 <= inertia_constant_s <= 3.0
    result = design(spec)
    assert result.status.tolist() == ["ok"]
    assert not result.period_overridden[0]
    expected_period_s = math.pi * e.stroke / (e.cylinders * omega)
    assert result.period_s[0] == pytest.approx(expected_period_s, rel=1e-12)
    assert bool(result.loop.stable[0])
    # a self-regulating engine has a gain margin upward; an open-loop unstable generator at
    # constant power may have its nearest one downward (a gain-reduction margin, < 0 dB): either
    # way a margin of more than 3 dB, the stability itself checked above
    if spec.model.load_exponent > 1.0:
        assert result.margins.gain_margin_db[0] > 3.0
    else:
        assert abs(result.margins.gain_margin_db[0]) > 3.0
    assert 0.0 < result.margins.phase_margin_deg[0] < 180.0
    assert math.isfinite(result.step.settling_time_s[0]) and result.step.settling_time_s[0] > 0.0


@pytest.mark.parametrize(
    "args, option, words",
    [
        (["--droop", "4"], "--droop", 'must be 0 unless design.method = "place"'),
        (
            ["--vary", "model.friction_power_pct=10,99"],
            "--vary model.friction_power_pct",
            "must be below 100 x model.transmission_efficiency",
        ),
        (["--vary", "engine.rack=0.5,0.95"], "--vary engine.rack", "must be >= engine.rack = 0.95 (got 0.9)"),
    ],
)
def test_a_sweep_is_held_to_the_specs_cross_key_rules_named_by_its_option(tmp_path, args, option, words):
    """One source for the rules between keys: a grid that breaks one is refused with the spec's
    own words, named by the option that sweeps the key."""
    from click.testing import CliRunner

    from dieselz.cli import main

    spec = tmp_path / "e.toml"
    spec.write_text(PAPER_FILE.read_text().replace("[engine]", "[engine]\nrack_max = 0.9"))
    res = CliRunner().invoke(main, ["sweep", str(spec), *args])
    assert res.exit_code == 2, res.output
    assert f"dieselz: error: {option}: {words}" in res.stderr, res.stderr
    # the same rule, the same words, in a spec
    key = option.split()[-1] if option.startswith("--vary") else "governor.droop_pct"
    value = {"--droop": "4.0", "--vary model.friction_power_pct": "99.0", "--vary engine.rack": "0.95"}[option]
    section, name = key.split(".")
    text = spec.read_text()
    text = (
        text.replace(f"[{section}]", f"[{section}]\n{name} = {value}")
        if f"[{section}]" in text
        else text + f"\n[{section}]\n{name} = {value}\n"
    )
    text = "\n".join(
        line for line in text.splitlines() if not line.startswith(f"{name} =") or line == f"{name} = {value}"
    )
    with pytest.raises(SpecError) as info:
        parse_spec(text)
    assert any(words in p for p in info.value.problems), info.value.problems


def spec_text(extra):
    return SPEC.read_text() + "\n" + extra


@pytest.mark.parametrize(
    "extra,problem",
    [
        ('[governor]\nspeed_measurement = "average"', "governor.speed_measurement: must be one of"),
        ("[governor]\nspeed_measurement = 1", "governor.speed_measurement: must be a non-empty string"),
        ("[governor]\ncomputation_delay = 3", "governor.computation_delay: must be one of 0, 1, 2"),
        ("[governor]\ncomputation_delay = 1.0", "governor.computation_delay: must be an integer"),
        ("[governor]\ncomputation_delay = true", "governor.computation_delay: must be an integer"),
        ("[governor]\ndroop = 1", "governor.droop: unknown key"),
    ],
)
def test_bad_governor_keys_are_named(extra, problem):
    with pytest.raises(SpecError) as info:
        parse_spec(spec_text(extra))
    assert any(p.startswith(problem) for p in info.value.problems), info.value.problems


def test_bad_injection_delay_is_named():
    text = SPEC.read_text().replace("[model]", "[model]\ninjection_delay_deg = -5")
    if "[model]" not in SPEC.read_text():
        text = SPEC.read_text() + "\n[model]\ninjection_delay_deg = -5\n"
    with pytest.raises(SpecError) as info:
        parse_spec(text)
    assert any(p.startswith("model.injection_delay_deg: must be >= 0") for p in info.value.problems)


# the library names spec keys, the CLI names its flags
def test_library_errors_name_the_spec_key():
    with pytest.raises(SpecError) as info:
        load_spec(SPEC).with_overrides(damping_ratio=1.5)
    assert info.value.problems == ["design.damping_ratio: must be < 1 (got 1.5)"]
    with pytest.raises(SpecError) as info:
        load_spec(SPEC).with_overrides(period_s=-1, computation_delay=5)
    assert [p.split(":")[0] for p in info.value.problems] == ["design.period_s", "governor.computation_delay"]
    res = run("design", SPEC, "--damping", "1.5", "--no-plots")
    assert res.exit_code == 2 and "--damping: must be < 1" in res.stderr


TEXT = SPEC.read_text()


# the 5RTA58's figures (engines/5rta58.toml), for the plausibility ranges' figures computed by hand
RPM, POWER_KW, FUEL_KG_S, INERTIA = 115.0, 5963.0, 0.2958, 68504.8


def with_line(text, old, new):
    assert old in text
    return text.replace(old, new)


def write(tmp_path, name, text):
    path = tmp_path / name
    path.write_text(text)
    return path


def inertia_constant_s(inertia, rpm, power_kw):
    omega = rpm * 2 * math.pi / 60
    return inertia * omega**2 / (2 * power_kw * 1e3)


# (the line changed, the key the message must name, a figure it must show, the slip it names)
SLIPS = {
    # rpm in rad/s: 115 rpm = 12.04 rad/s; H = J omega^2 / (2 P) falls by (60 / 2 pi)^2
    "rpm_in_rad_s": (
        "rpm = 115.0",
        "rpm = 12.04",
        "engine.inertia_kgm2",
        f"{inertia_constant_s(INERTIA, 12.04, POWER_KW):.3g} s",
        "rad/s",
    ),
    # power in W: SFOC = 0.2958 kg/s / 5963000 kW = 0.179 g/kWh
    "power_in_w": (
        "power_kw = 5963.0",
        "power_kw = 5963000.0",
        "engine.power_kw",
        f"{FUEL_KG_S * 3.6e6 / 5963000.0:.3g} g/kWh",
        "W",
    ),
    # fuel in kg/h: 0.2958 kg/s = 1064.9 kg/h, SFOC 1064.9 x 3.6e6 / 5963 g/kWh = 643 kg/kWh
    "fuel_in_kg_h": (
        "fuel_rate_kg_s = 0.2958",
        "fuel_rate_kg_s = 1064.9",
        "engine.fuel_rate_kg_s",
        f"{1064.9 * 3.6e6 / POWER_KW / 1000:.3g} kg/kWh",
        "kg/h",
    ),
    # the paper's 75 degrees in radians
    "pressure_buildup_in_rad": (
        "pressure_buildup_deg = 75.0",
        f"pressure_buildup_deg = {math.radians(75):.4f}",
        "model.pressure_buildup_deg",
        "2 pi",
        "radians",
    ),
    # the inertia, 10,000 times the paper's: H = 8.33e3 s
    "inertia_10000_times": (
        "inertia_kgm2 = 68504.8",
        "inertia_kgm2 = 685048000.0",
        "engine.inertia_kgm2",
        f"{inertia_constant_s(685048000.0, RPM, POWER_KW):.3g} s",
        None,
    ),
}


@pytest.mark.parametrize("name", sorted(SLIPS))
def test_a_unit_slip_is_refused_naming_the_key_and_the_derived_figure(tmp_path, name):
    old, new, key, figure, slip = SLIPS[name]
    path = write(tmp_path, f"{name}.toml", with_line(TEXT, old, new))
    for args in (["validate", path], ["design", path, "--out", tmp_path / "out", "--no-plots"]):
        res = run(*args)
        assert res.exit_code == 2, (args, res.output)
        line = next(li for li in res.stderr.splitlines() if f": {key}:" in li)  # the line the key opens
        assert figure in line, line
        if slip is not None:
            assert f"{slip}" in line, line
        assert "Traceback" not in res.output
    assert not (tmp_path / "out").exists()


def test_allow_implausible_downgrades_to_a_warning_on_either_side_of_the_command(tmp_path):
    old, new, key, figure, _slip = SLIPS["fuel_in_kg_h"]
    path = write(tmp_path, "kgh.toml", with_line(TEXT, old, new))
    for args in (["--allow-implausible", "validate", path], ["validate", path, "--allow-implausible"]):
        res = run(*args)
        assert res.exit_code == 0, res.output
        assert res.stdout == f"{path}: ok (Sulzer 5RTA58)\n"
        warning = [li for li in res.stderr.splitlines() if li.startswith("dieselz: warning:")]
        assert len(warning) == 1 and key in warning[0] and figure in warning[0]


def test_the_library_refuses_it_unless_allowed():
    text = with_line(TEXT, "fuel_rate_kg_s = 0.2958", "fuel_rate_kg_s = 1064.9")
    with pytest.raises(SpecError) as info:
        parse_spec(text)
    assert [p.split(":")[0] for p in info.value.problems] == ["engine.fuel_rate_kg_s"]
    spec = parse_spec(text, allow_implausible=True)
    assert spec.engine.fuel_rate_kg_s == 1064.9 and len(spec.implausible) == 1


def test_every_shipped_engine_is_plausible():
    """The ranges hold the engines dieselz ships (their SFOC and H by hand: 168-210 g/kWh,
    0.52-1.78 s, well inside 150-260 g/kWh and 0.05-30 s)."""
    for path in sorted(ENGINES_DIR.glob("*.toml")):
        spec = parse_spec(path.read_text(), str(path))
        e = spec.engine
        assert 150 <= e.fuel_rate_kg_s * 3.6e6 / e.power_kw <= 260
        assert 0.05 <= inertia_constant_s(e.inertia_kgm2, e.rpm, e.power_kw) <= 30
        assert spec.implausible == ()


@pytest.mark.parametrize("inertia, wrong", [("1e30", "load_exponent"), ("1e-6", "root locus")])
def test_an_absurd_inertia_is_named_not_blamed_on_the_load_law(tmp_path, inertia, wrong):
    """Item 7: the messages were 'the slow pole is an integrator (model.load_exponent <= 1)'
    with k = 3, and 'the root locus never reaches the target damping'."""
    path = write(tmp_path, "j.toml", with_line(TEXT, "inertia_kgm2 = 68504.8", f"inertia_kgm2 = {inertia}"))
    res = run("design", path, "--out", tmp_path / "out", "--no-plots")
    assert res.exit_code == 2
    assert "engine.inertia_kgm2" in res.stderr and wrong not in res.stderr
    assert f"{inertia_constant_s(float(inertia), RPM, POWER_KW):.3g} s" in res.stderr


# --- hostile specs (issue 5): every bad input is a clear error, exit 2, and nothing is written
# tests/hostile/ holds one small spec per case (malformed TOML, wrong types, NaN and inf,
# negative and zero values, unknown keys, missing sections, duplicate keys, non-UTF-8 bytes,
# nesting and integers that break the parser); the huge file, a directory and missing paths are
# made at test time. Each goes through `dieselz validate` and `dieselz design` (CliRunner, and
# the installed console script in a real subprocess for a few); then a hypothesis fuzz test
# feeds random mutations of the shipped engines/*.toml to both commands: exit 0 or 2 only (1 is
# a --require failure, which these commands do not have; 3 is a bug), never a traceback, an
# exit-2 message that names the key, the position or the documented reason, and no file left.

ROOT = Path(__file__).resolve().parents[1]
HOSTILE = Path(__file__).resolve().parent / "hostile"
ENGINES = sorted((ROOT / "engines").glob("*.toml"))
CONSOLE_SCRIPT = Path(sys.executable).with_name("dieselz")


# What each corpus file's message must name: the dotted key, or where the parser stopped.
EXPECTED = {
    "binary_png_header": "not valid UTF-8 (byte 0, line 1)",
    "comments_only": "engine: missing section [engine]",
    "control_character": "(at line 2, column 15)",
    "damping_above_one": "design.damping_ratio: must be < 1",
    "damping_one": "design.damping_ratio: must be < 1",
    "deep_inline_tables": "nested too deeply (at line 17,",
    "deep_nesting": "nested too deeply (at line 17,",
    "duplicate_key": "(at line 7,",
    "duplicate_key_dotted": "(at line 17,",
    "duplicate_table": "(at line 18,",
    "efficiency_above_one": "model.transmission_efficiency: must be <= 1",
    "empty": "engine: missing section [engine]",
    "inf_by_overflow": "engine.inertia_kgm2: must be finite",
    "inf_negative_inertia": "engine.inertia_kgm2: must be finite",
    "inf_period": "design.period_s: must be finite",
    "inf_power": "engine.power_kw: must be finite",
    "long_integer_literal": "more than 4300 digits (at line 3, column 13)",
    "missing_engine_section": "engine: missing section [engine]",
    "missing_every_engine_key": "engine.inertia_kgm2: missing required key",
    "missing_key": "engine.inertia_kgm2: missing required key",
    "nan_damping": "design.damping_ratio: must be finite",
    "nan_efficiency": "model.transmission_efficiency: must be finite",
    "nan_negative_fuel": "engine.fuel_rate_kg_s: must be finite",
    "nan_rpm": "engine.rpm: must be finite",
    "negative_cylinders": "engine.cylinders: must be >= 1",
    "negative_inertia": "engine.inertia_kgm2: must be > 0",
    "negative_period": "design.period_s: must be > 0",
    "negative_pressure_buildup": "model.pressure_buildup_deg: must be > 0",
    "negative_rpm": "engine.rpm: must be > 0",
    "negative_zero_inertia": "engine.inertia_kgm2: must be > 0",
    "non_utf8_latin1": "not valid UTF-8 (byte 18, line 2)",
    "non_utf8_lone_continuation": "not valid UTF-8 (byte 246, line 17)",
    "nul_byte": "(at line 4, column 11)",
    "pressure_buildup_above_720": "model.pressure_buildup_deg: must be <= 720",
    "rack_above_full": "engine.rack: must be <= 1",
    "rack_max_below_rack": "engine.rack_max: must be >= engine.rack",
    "stroke_three": "engine.stroke: must be one of 2, 4",
    "syntax_bad_number": "(at line 5, column 12)",
    "syntax_bare_word": "(at line 5, column 7)",
    "syntax_comma_decimal": "(at line 8, column 9)",
    "syntax_missing_equals": "(at line 5, column 5)",
    "syntax_missing_value": "(at line 5, column 6)",
    "syntax_unclosed_table": "(at line 1, column 8)",
    "syntax_unterminated_string": "(at line 2, column 22)",
    "too_many_cylinders": "engine.cylinders: must be <= 100",
    "type_array_for_number": "engine.power_kw: must be a number",
    "type_bool_for_integer": "engine.cylinders: must be an integer",
    "type_date_for_number": "engine.rpm: must be a number",
    "type_empty_name": "engine.name: must be a non-empty string",
    "type_float_for_integer": "engine.cylinders: must be an integer",
    "type_huge_hex_integer": "engine.rpm: must be finite (got an integer of more than 4300 digits)",
    "type_number_for_name": "engine.name: must be a non-empty string",
    "type_section_is_a_value": "engine: must be a table [engine]",
    "type_section_is_an_array_of_tables": "engine: must be a table [engine]",
    "type_string_for_number": "engine.rpm: must be a number (got '115.0')",
    "type_table_for_number": "engine.inertia_kgm2: must be a number",
    "type_time_for_number": "engine.rpm: must be a number",
    "unknown_key_extra": "design.zeta: unknown key",
    "unknown_key_typo": "engine.rmp: unknown key",
    "unknown_section": "desgin: unknown section",
    "unknown_top_level_key": "version: unknown section",
    "utf16": "not valid UTF-8 (byte 0, line 1)",
    "utf8_bom": "(at line 1, column 1)",
    "whitespace_only": "engine: missing section [engine]",
    "zero_cylinders": "engine.cylinders: must be >= 1",
    "zero_damping": "design.damping_ratio: must be > 0",
    "zero_efficiency": "model.transmission_efficiency: must be > 0",
    "zero_fuel": "engine.fuel_rate_kg_s: must be > 0",
    "zero_period": "design.period_s: must be > 0",
    "zero_power": "engine.power_kw: must be > 0",
    "zero_rack": "engine.rack: must be > 0",
    "zero_rpm": "engine.rpm: must be > 0",
}


CORPUS = sorted(HOSTILE.glob("*.toml"))


def invoke(*args):
    return CliRunner().invoke(main, [str(a) for a in args])


def assert_clean_failure(res, fragment, out_dir=None):
    """Exit 2, the fragment on stderr after 'dieselz: error:', no traceback, nothing written."""
    assert res.exit_code == 2, (res.exit_code, res.output)
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    assert "dieselz: error:" in res.stderr
    assert fragment in res.stderr, res.stderr
    if out_dir is not None:
        assert not out_dir.exists() or not any(out_dir.iterdir()), os.listdir(out_dir)


def test_the_corpus_is_complete():
    assert {p.stem for p in CORPUS} == set(EXPECTED)
    assert all(p.stat().st_size < 64 * 1024 for p in CORPUS)  # small files only


@pytest.mark.parametrize("path", CORPUS, ids=lambda p: p.stem)
def test_hostile_spec_is_a_clear_error(path, tmp_path):
    fragment = EXPECTED[path.stem]
    assert_clean_failure(invoke("validate", path), fragment)
    out = tmp_path / "out"
    assert_clean_failure(invoke("design", path, "--no-plots", "--out", out), fragment, out)


def test_every_problem_is_reported_with_its_file(tmp_path):
    """validate with several files: each bad one named, the good ones ok, exit 2."""
    good = ROOT / "engines" / "5rta58.toml"
    res = invoke("validate", good, HOSTILE / "nan_rpm.toml", HOSTILE / "unknown_section.toml")
    assert res.exit_code == 2
    assert f"{good}: ok" in res.stdout
    assert "nan_rpm.toml: engine.rpm: must be finite" in res.stderr
    assert "unknown_section.toml: desgin: unknown section" in res.stderr
    assert "2 of 3 spec(s) invalid" in res.stderr


def test_huge_file(tmp_path):
    big = tmp_path / "huge.toml"
    body = (ROOT / "engines" / "5rta58.toml").read_text()
    big.write_text(body + ("# padding " + "x" * 90 + "\n") * (MAX_SPEC_BYTES // 100 + 10))
    assert big.stat().st_size > MAX_SPEC_BYTES
    out = tmp_path / "out"
    assert_clean_failure(invoke("validate", big), f"larger than {MAX_SPEC_BYTES} bytes")
    assert_clean_failure(invoke("design", big, "--no-plots", "--out", out), "larger than", out)


def test_just_under_the_size_limit_is_read(tmp_path):
    spec = tmp_path / "padded.toml"
    body = (ROOT / "engines" / "5rta58.toml").read_text()
    spec.write_text(body + "#" * (MAX_SPEC_BYTES - len(body.encode()) - 1) + "\n")
    assert spec.stat().st_size == MAX_SPEC_BYTES
    assert invoke("validate", spec).exit_code == 0


@pytest.mark.parametrize("kind", ["directory", "missing", "missing_parent", "under_a_file", "empty_name"])
def test_not_a_file(kind, tmp_path):
    path = {
        "directory": tmp_path,
        "missing": tmp_path / "nope.toml",
        "missing_parent": tmp_path / "no" / "such" / "dir" / "x.toml",
        "under_a_file": tmp_path / "plain.txt" / "x.toml",
        "empty_name": "",
    }[kind]
    (tmp_path / "plain.txt").write_text("not a directory\n")
    fragment = "is a directory" if kind == "directory" else "no such file"
    out = tmp_path / "out"
    assert_clean_failure(invoke("validate", path), fragment)
    assert_clean_failure(invoke("design", path, "--no-plots", "--out", out), fragment, out)


@pytest.mark.parametrize(
    "option, value, fragment",
    [
        ("--period", "nan", "--period: must be finite"),
        ("--period", "inf", "--period: must be finite"),
        ("--period", "-0.1", "--period: must be > 0"),
        ("--period", "0", "--period: must be > 0"),
        ("--damping", "1", "--damping: must be < 1"),
        ("--damping", "-inf", "--damping: must be finite"),
        ("--damping", "0", "--damping: must be > 0"),
        ("--period", "fast", "'fast' is not a valid float"),
    ],
)
def test_bad_overrides(option, value, fragment, tmp_path):
    out = tmp_path / "out"
    res = invoke("design", ROOT / "engines" / "5rta58.toml", option, value, "--no-plots", "--out", out)
    assert res.exit_code == 2 and fragment in res.stderr and "Traceback" not in res.output, res.output
    assert not out.exists()


@pytest.mark.parametrize(
    "name", ["syntax_bad_number", "non_utf8_latin1", "deep_nesting", "long_integer_literal", "nan_rpm"]
)
def test_console_script_in_a_subprocess(name, tmp_path):
    """The installed `dieselz` in a fresh interpreter (its own recursion depth, its own
    stderr, no CliRunner): exit 2, the message, no traceback, nothing written."""
    assert CONSOLE_SCRIPT.exists(), CONSOLE_SCRIPT
    out = tmp_path / "out"
    for args in (
        ["validate", HOSTILE / f"{name}.toml"],
        ["design", HOSTILE / f"{name}.toml", "--no-plots", "--out", out],
    ):
        proc = subprocess.run(
            [str(CONSOLE_SCRIPT), *map(str, args)], capture_output=True, text=True, timeout=120, cwd=tmp_path
        )
        assert proc.returncode == 2, (proc.returncode, proc.stderr)
        assert EXPECTED[name] in proc.stderr
        assert "Traceback" not in proc.stderr + proc.stdout
        assert proc.stdout == ""
    assert not out.exists()


@pytest.mark.parametrize("option, value", [("--period", "1e300"), ("--period", "1e-300")])
def test_console_script_absurd_but_valid_values(option, value, tmp_path):
    """A value the schema admits but no engine has: exit 2 with the documented reason, and
    numpy's overflow warnings (with their source lines) kept off the user's terminal."""
    out = tmp_path / "out"
    proc = subprocess.run(
        [
            str(CONSOLE_SCRIPT),
            "design",
            str(ROOT / "engines" / "5rta58.toml"),
            option,
            value,
            "--no-plots",
            "--out",
            str(out),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env={k: v for k, v in os.environ.items() if k != "DIESELZ_DEBUG"},
    )
    assert proc.returncode == 2, proc.stderr
    assert REASONS["degenerate_plant"] in proc.stderr
    assert "Warning" not in proc.stderr and "Traceback" not in proc.stderr
    assert proc.stderr.count("\n") == 1
    assert not out.exists()


def test_console_script_not_a_file(tmp_path):
    proc = subprocess.run(
        [str(CONSOLE_SCRIPT), "validate", str(tmp_path), str(tmp_path / "nope.toml")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert "is a directory" in proc.stderr and "no such file" in proc.stderr
    assert "Traceback" not in proc.stderr


SPEC_5RTA58 = ROOT / "engines" / "5rta58.toml"


# --- the fuzz test ------------------------------------------------------------------------

_REASONS = "|".join(re.escape(v) for v in REASONS.values())


_NAMED = re.compile(
    r"(?P<key>^[^:]+: (unknown section|unknown key|missing|must ))"  # a key or section
    r"|(?P<position>^TOML syntax error: .*\(at (line \d+, column \d+|end of document)\)$)"  # where it stopped
    r"|(?P<bytes>^not valid UTF-8 \(byte \d+, line \d+\)$)"
    r"|(?P<reason>: no design at damping .*: (" + _REASONS + r")( \(.+\))?$)"
)  # a documented reason, with what to ask for instead where there is something (pipeline._refusal_detail)


def names_the_problem(stderr, spec):
    """Every 'dieselz: error:' line names its key, its position or its documented reason;
    returns the kinds of naming seen."""
    lines = [line for line in stderr.splitlines() if line.startswith("dieselz: error: ")]
    assert lines, stderr
    kinds = set()
    for line in lines:
        rest = line[len("dieselz: error: ") :]
        rest = rest[len(f"{spec}: ") :] if rest.startswith(f"{spec}: ") else rest
        match = _NAMED.search(rest)
        assert match, line
        kinds.add(match.lastgroup)
    return kinds


def _toml_float(x):
    if math.isnan(x):
        return "nan"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


toml_scalars = st.one_of(
    st.integers().map(str),
    st.integers(-(10**30), 10**30).map(str),
    st.floats().map(_toml_float),
    st.floats(-1e3, 1e3).map(_toml_float),
    st.booleans().map(lambda b: "true" if b else "false"),
    st.text(max_size=12).map(json.dumps),
    st.dates().map(datetime.date.isoformat),
    st.datetimes().map(lambda d: d.isoformat()),
    st.lists(st.integers(-9, 9), max_size=3).map(lambda v: "[" + ", ".join(map(str, v)) + "]"),
    st.sampled_from(
        [
            "nan",
            "+inf",
            "-inf",
            "-nan",
            "0",
            "-0.0",
            "1e-300",
            "1e300",
            "5e-324",
            "0x7f",
            "0o17",
            "0b101",
            "1_000",
            '""',
            "''",
            "{}",
            "[]",
            "{ a = 1 }",
            "'''x'''",
            "1979-05-27T07:32:00Z",
        ]
    ),
)


mutations = st.one_of(
    st.tuples(st.just("flip"), st.integers(0, 10**6), st.integers(1, 255)),
    st.tuples(st.just("delete_line"), st.integers(0, 10**6)),
    st.tuples(st.just("duplicate_line"), st.integers(0, 10**6)),
    st.tuples(st.just("swap_lines"), st.integers(0, 10**6), st.integers(0, 10**6)),
    st.tuples(st.just("replace_value"), st.integers(0, 10**6), toml_scalars),
    st.tuples(st.just("truncate"), st.integers(0, 10**6)),
    st.tuples(st.just("insert"), st.integers(0, 10**6), st.binary(min_size=1, max_size=8)),
)


def mutate(data: bytes, ops) -> bytes:
    for op in ops:
        kind = op[0]
        lines = data.split(b"\n")
        if kind == "flip" and data:
            i = op[1] % len(data)
            data = data[:i] + bytes([data[i] ^ op[2]]) + data[i + 1 :]
        elif kind == "delete_line":
            del lines[op[1] % len(lines)]
            data = b"\n".join(lines)
        elif kind == "duplicate_line":
            i = op[1] % len(lines)
            lines.insert(i, lines[i])
            data = b"\n".join(lines)
        elif kind == "swap_lines":
            i, j = op[1] % len(lines), op[2] % len(lines)
            lines[i], lines[j] = lines[j], lines[i]
            data = b"\n".join(lines)
        elif kind == "replace_value":
            assigned = [k for k, line in enumerate(lines) if re.match(rb"\s*[A-Za-z_]+\s*=", line)]
            if assigned:
                k = assigned[op[1] % len(assigned)]
                key = lines[k].split(b"=", 1)[0]
                lines[k] = key + b"= " + op[2].encode("utf-8", "surrogatepass")
                data = b"\n".join(lines)
        elif kind == "truncate":
            data = data[: op[1] % (len(data) + 1)]
        elif kind == "insert":
            i = op[1] % (len(data) + 1)
            data = data[:i] + op[2] + data[i:]
    return data


FUZZ_EXAMPLES = settings().max_examples * 3 if DEEP else 50


@settings(max_examples=FUZZ_EXAMPLES)
# found by a deep run: rpm = 5e-324 underflowed the swept volume's flow in the bmep rule (exit 3)
@example(engine=ROOT / "engines" / "cat3516-genset.toml", ops=[("replace_value", 521, "5e-324")])
# found by a deep run: damping 0.25, no design; the refusal's least Ms was not taken as naming it
@example(engine=ROOT / "engines" / "cat3516-genset.toml", ops=[("replace_value", 12, "0.25")])
@given(st.sampled_from(ENGINES), st.lists(mutations, min_size=1, max_size=3))
def test_fuzzed_engine_files(tmp_path_factory, engine, ops):
    tmp = tmp_path_factory.mktemp("fuzz")
    spec = tmp / engine.name
    spec.write_bytes(mutate(engine.read_bytes(), ops))
    out = tmp / "out"
    results = {"validate": invoke("validate", spec), "design": invoke("design", spec, "--no-plots", "--out", out)}
    for command, res in results.items():
        assert res.exit_code in (0, 2), (command, res.exit_code, res.output)
        assert res.exception is None or isinstance(res.exception, SystemExit), (command, repr(res.exception))
        assert "Traceback" not in res.output and "internal error" not in res.output
        if res.exit_code == 2:
            names_the_problem(res.stderr, spec)
    event(f"exit {results['design'].exit_code}")
    if results["validate"].exit_code == 2:
        for kind in sorted(names_the_problem(results["validate"].stderr, spec)):
            event(f"named by {kind}")
    # validate designs the spec at its own [design] settings, so the two agree.
    assert results["validate"].exit_code == results["design"].exit_code, {k: r.output for k, r in results.items()}
    if results["design"].exit_code == 2:
        assert not out.exists() or not any(out.iterdir()), os.listdir(out)
    else:
        assert sorted(os.listdir(out)) == ["report.json", "report.md"]
        assert json.loads((out / "report.json").read_text())["controller"]["status"] == "ok"


@settings(max_examples=FUZZ_EXAMPLES // 3)
@example(engine=ROOT / "engines" / "5rta58.toml", ops=[("replace_value", 860493, "54981347925184")])
@given(st.sampled_from(ENGINES), st.lists(mutations, min_size=1, max_size=3))
def test_a_fuzzed_spec_that_designs_is_a_stable_design(tmp_path_factory, engine, ops):
    """Exit 0 is a stable closed loop whose designed pair has the spec's damping: never a wrong
    controller, silently. Where the slowest closed-loop mode is real (a stable plant pole that
    the paper's and place's rule keep: a propeller law's slow pole), the report has no dominant
    pair's damping, and the pair is among the other poles (on the negative real axis where the
    automatic wn reaches Nyquist, its damping still the spec's)."""
    tmp = tmp_path_factory.mktemp("fuzz")
    spec = tmp / engine.name
    spec.write_bytes(mutate(engine.read_bytes(), ops))
    res = invoke("design", spec, "--json", "--no-plots", "--out", tmp / "out")
    if res.exit_code == 0:
        report = json.loads(res.stdout)
        loop = report["closed_loop"]
        assert loop["stable"], report["engine"]
        target = report["spec"]["design"]["damping_ratio"]
        if loop["damping_ratio"] is None:
            assert any(abs(z - target) <= 1e-6 for z in loop["pole_damping_ratios"]), report["engine"]
        else:
            assert abs(loop["damping_ratio"] - target) <= 1e-6, report["engine"]


# --- [actuator] ---------------------------------------------------------------------------


def test_actuator_is_absent_by_default_and_read_when_given():
    assert parse_spec(toml_text()).actuator is None
    a = parse_spec(toml_text(extra="\n[actuator]\ntime_constant_s = 0.05\nrate_limit_per_s = 5\n")).actuator
    assert (a.time_constant_s, a.rate_limit_per_s) == (0.05, 5.0)
    a = parse_spec(toml_text(extra="\n[actuator]\nrate_limit_per_s = 2.0\n")).actuator
    assert (a.time_constant_s, a.rate_limit_per_s) == (None, 2.0)


@pytest.mark.parametrize(
    "body,problem",
    [
        ("time_constant_s = 0", "actuator.time_constant_s: must be > 0 (got 0)"),
        ("time_constant_s = 50", "actuator.time_constant_s: must be <= 1 (got 50)"),  # 50 ms written as 50
        ("rate_limit_per_s = -1.0", "actuator.rate_limit_per_s: must be > 0 (got -1.0)"),
        ('time_constant_s = "fast"', "actuator.time_constant_s: must be a number (got 'fast')"),
        ("tau = 0.05", "actuator.tau: unknown key (expected one of time_constant_s, rate_limit_per_s)"),
        ("", "actuator: give time_constant_s, rate_limit_per_s or both (an empty [actuator] is no actuator)"),
    ],
)
def test_a_bad_actuator_names_its_key(body, problem, tmp_path):
    text = toml_text(extra=f"\n[actuator]\n{body}\n")
    assert problems_of(text) == [problem]
    path = tmp_path / "bad.toml"
    path.write_text(text)
    res = run("design", path, "--no-plots", "--out", tmp_path / "out")
    assert res.exit_code == 2 and problem in res.stderr and "Traceback" not in res.output
