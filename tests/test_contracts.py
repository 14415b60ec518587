"""``docs/contracts.md`` is kept honest: it documents what the code reads and writes.

* every field of :class:`~sqp_tan.campaign.scenario.Scenario` has a row in the table of
  TOML keys;
* every option of ``sqp-tan run`` has a row in the command-line tables, with the
  default its ``--help`` shows and every choice it accepts; every option of the
  other subcommands and every exit code appear;
* every array of a run file (``run_record._ARRAY_FIELDS``) has a row, and every
  entry of a real run file is named;
* every top-level, scenario and per-policy key of a real (tiny) campaign's
  ``summary.json`` has a row, and every nested key is named;
* no file of the repository cites the design notes that are not part of it.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from sqp_tan import cli, run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.loop.record import _ARRAY_FIELDS, RunResult
from sqp_tan.world.geo import GeoReference, LocalFrame

ROOT = Path(__file__).resolve().parents[1]
PAGE = (ROOT / "docs" / "contracts.md").read_text(encoding="utf-8")
#: the page without its fenced code blocks (a TOML comment is not a heading)
TEXT = re.sub(r"^```.*?^```[ \t]*$", "", PAGE, flags=re.MULTILINE | re.DOTALL)


def section(title: str, text: str = TEXT) -> str:
    """The text under the heading ``title`` up to the next heading of the same or a
    higher level."""
    m = re.search(rf"^(#+) {re.escape(title)}\s*$", text, re.MULTILINE)
    assert m, f"docs/contracts.md has no heading {title!r}"
    level = len(m.group(1))
    end = re.search(rf"^#{{1,{level}}} ", text[m.end():], re.MULTILINE)
    return text[m.end():m.end() + end.start() if end else len(text)]


def first_cells(text: str) -> list[str]:
    """The first cell of every table row of ``text``."""
    return [line.split("|")[1].strip() for line in text.splitlines()
            if line.startswith("|") and not set(line) <= set("|- ")]


def rows_naming(name: str, text: str) -> list[str]:
    """Table rows whose first cell names ``name`` in backticks (alone, with its
    metavar or choices, as ``name.sub`` or in a list such as ``a``, ``name``)."""
    pat = re.compile(rf"`{re.escape(name)}(?:[ .`][^`]*)?`")
    return [line for line in text.splitlines()
            if line.startswith("|") and pat.search(line.split("|")[1])]


def names(text: str) -> set[str]:
    """Every word-like name (letters, digits, ``_``, ``-``) of ``text``."""
    return set(re.findall(r"[A-Za-z_][\w-]*", text))


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    """One tiny paired campaign (T = 3, N = 200, 2 runs of both policies)."""
    out = tmp_path_factory.mktemp("contracts") / "out"
    sc = Scenario.default(T=3, N=200, Ns=8, runs=2)
    res = run_campaign(sc, ("fisher", "straight"), out, progress=False)
    summary = json.loads((out / "summary.json").read_text())
    return summary, res.run_files["fisher"][0]


# ----------------------------------------------------------------------------- scenario
def test_every_scenario_key_has_a_row():
    keys = section("Keys", section("Scenario files (TOML)"))
    documented = {c for c in first_cells(keys) if c.startswith("`")}
    fields = list(Scenario.keys())
    missing = [f for f in fields if f"`{f}`" not in documented]
    assert not missing, f"Scenario fields without a row in docs/contracts.md: {missing}"
    extra = sorted(c.strip("`") for c in documented if c.strip("`") not in fields)
    assert not extra, f"rows of docs/contracts.md that are not Scenario fields: {extra}"


# ----------------------------------------------------------------------------- CLI
def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def _long_options(p: argparse.ArgumentParser):
    for a in p._actions:
        longs = [o for o in a.option_strings if o.startswith("--") and o != "--help"]
        if longs:
            yield longs[0], a


def test_every_run_option_has_a_row_with_its_default_and_choices():
    text = section("`sqp-tan run`")
    fields = set(Scenario.keys())
    problems = []
    for opt, action in _long_options(_subparsers()["run"]):
        rows = rows_naming(opt, text)
        if len(rows) != 1:
            problems.append(f"{opt}: {len(rows)} rows")
            continue
        row = rows[0]
        cells = [c.strip() for c in row.split("|")[1:-1]]
        if len(cells) != 4:
            problems.append(f"{opt}: expected 4 cells (option, meaning, default, key)")
            continue
        shown = re.search(r"\[([^\[\]]*)\]\s*$", action.help or "")
        if shown and not cells[2].startswith(shown.group(1)):
            problems.append(f"{opt}: default [{shown.group(1)}] of --help is not the "
                            f"row's {cells[2]!r}")
        if cells[3] != "—" and cells[3].strip("`") not in fields:
            problems.append(f"{opt}: {cells[3]} is not a scenario key")
        for choice in action.choices or ():
            if not re.search(rf"[{{,`]{re.escape(str(choice))}[}},`]", row):
                problems.append(f"{opt}: choice {choice!r} not in its row")
    assert not problems, "docs/contracts.md, sqp-tan run: " + "; ".join(problems)


def test_every_subcommand_and_its_options_are_documented():
    subs = _subparsers()
    assert set(subs) >= {"run", "compare", "export", "infomap"}
    missing = []
    for name, p in subs.items():
        text = section(f"`sqp-tan {name}`")   # a heading per subcommand
        for opt, _ in _long_options(p):
            if opt == "--verbose" and name != "run":
                continue  # documented once, for every subcommand, above
            if not re.search(rf"`{re.escape(opt)}[ `]", text):
                missing.append(f"{name} {opt}")
    assert not missing, f"options missing from docs/contracts.md: {missing}"


def test_exit_codes_have_rows():
    codes = re.findall(r"^\s+(\d+)\s", cli._EXIT_CODES, re.MULTILINE)
    assert {"0", "1", "2", "130"} <= set(codes)
    documented = {c for c in first_cells(section("Exit codes")) if c.isdigit()}
    assert set(codes) == documented, (codes, documented)


# ----------------------------------------------------------------------------- run files
def test_the_run_arrays_table_is_the_schema():
    """The table of run-file arrays is the one the schema renders, row for row."""
    from sqp_tan.loop.record import run_arrays_table

    assert run_arrays_table() in PAGE, "regenerate the table with run_arrays_table()"


def test_run_files_hold_what_the_schema_says(campaign):
    from sqp_tan.loop.record import RUN_ARRAYS

    _, run_file = campaign
    run = RunResult.load(run_file)
    T = run.T
    for f in RUN_ARRAYS:
        a = getattr(run, f.name)
        sizes = {"T+1": T + 1, "T": T}
        want = [sizes.get(d, d) for d in f.shape]
        got = [a.shape[i] if isinstance(d, int) or d in sizes else d
               for i, d in enumerate(f.shape)]
        assert a.ndim == len(f.shape) and got == want, (f.name, a.shape, f.shape)
        assert a.dtype == np.dtype(f.dtype), (f.name, a.dtype, f.dtype)


def test_every_run_file_array_has_a_row(campaign):
    arrays = section("Arrays", section("Run files `runs/<policy>_<r:04d>.npz`"))
    missing = [k for k in _ARRAY_FIELDS if not rows_naming(k, arrays)]
    assert not missing, f"run-file arrays without a row in docs/contracts.md: {missing}"
    _, run_file = campaign
    with np.load(run_file, allow_pickle=False) as f:
        entries = set(f.files)
    assert set(_ARRAY_FIELDS) <= entries
    scalars = section("Scalar and JSON entries")
    missing = sorted(k for k in entries - set(_ARRAY_FIELDS) if not rows_naming(k, scalars))
    assert not missing, f"run-file entries without a row in docs/contracts.md: {missing}"


# ----------------------------------------------------------------------------- summary
def _leaf_keys(d: dict) -> set[str]:
    out = set()
    for k, v in d.items():
        out.add(k)
        if isinstance(v, dict):
            out |= _leaf_keys(v)
    return out


def test_every_summary_key_is_documented(campaign):
    summary, _ = campaign
    text = section("`summary.json`")
    assert "comparison" in summary
    top = section("Top level", text)
    missing = [k for k in list(summary) + ["warnings"] if not rows_naming(k, top)]
    scen = section("`scenario`", text)
    fields = set(Scenario.keys())
    missing += [f"scenario.{k}" for k in summary["scenario"]
                if k not in fields and not rows_naming(k, scen)]
    georef = rows_naming("terrain_georef", scen)
    missing += ["scenario.terrain_georef"] * (not georef)
    # not written for the analytic map of the tiny campaign: its keys come from the code
    georef_keys = {f.name for f in dataclasses.fields(GeoReference)}
    georef_keys |= set(LocalFrame(lon0=-84.25, lat0=36.3).to_dict())
    missing += [f"scenario.terrain_georef.{k}" for k in georef_keys - names(" ".join(georef))]
    pol = section("`policies.<name>`", text)
    for name, p in summary["policies"].items():
        for k, v in p.items():
            rows = rows_naming(k, pol)
            if not rows:
                missing.append(f"policies.{name}.{k}")
            elif isinstance(v, dict) and k != "events":
                sub = names(" ".join(rows))
                missing += [f"policies.{name}.{k}.{s}" for s in _leaf_keys(v) - sub]
        missing += [f"events.{e}" for e in set(p["events"]) - names(pol)]
    cmp_ = section("`comparison`", text)
    missing += [f"comparison.{k}" for k in summary["comparison"] if not rows_naming(k, cmp_)]
    assert not missing, f"summary.json keys missing from docs/contracts.md: {sorted(set(missing))}"


# ----------------------------------------------------------------------------- citations
_SUFFIXES = {".py", ".md", ".rst", ".toml", ".txt", ".cfg", ".ipynb", ".json"}


def test_nothing_cites_files_outside_the_repository():
    # spelled in two parts, so that this file does not match itself
    needle = re.compile("DESIGN" + r"\.md|/work" + "/shared", re.IGNORECASE)
    files = [ROOT / "README.md"]
    for folder in ("sqp_tan", "tests", "docs", "examples", "benchmarks"):
        files += [p for p in (ROOT / folder).rglob("*")
                  if p.suffix in _SUFFIXES and "_build" not in p.parts]
    assert len(files) > 50, "the search did not find the repository's files"
    hits = []
    for p in files:
        rel = p.relative_to(ROOT).as_posix()
        if not p.is_file():
            continue
        for n, line in enumerate(p.read_text(encoding="utf-8", errors="replace").splitlines()):
            if needle.search(line):
                hits.append(f"{rel}:{n + 1}")
    assert not hits, f"citations of files outside the repository: {hits}"
