"""Run files written before the package moved into stage subpackages still resume.

``tests/data/flat_layout_campaign`` is a 1-run campaign (``sqp-tan run --T 3
--particles 200 --ns 10 --runs 1 --seed 3``) written by the flat layout of the
package (release 0.1.0, before the move). The content hash of a run must not
depend on where a class lives, so the same command today reuses both files,
computes nothing, and writes the same summary numbers.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np

from sqp_tan import cli
from sqp_tan._moved import published_name
from sqp_tan.loop.record import RUN_ARRAYS, RunResult

DATA = Path(__file__).parent / "data" / "flat_layout_campaign"
# (the estimator is named: it was the default then, and the default is "auto" now)
ARGS = ["run", "--T", "3", "--particles", "200", "--ns", "10", "--runs", "1", "--seed", "3",
        "--estimator", "pf", "--no-plots"]


def without_timing(obj):
    """A summary without its timing fields (the only numbers that differ run to run) and
    without the intervals, which the flat layout's release did not write yet."""
    if isinstance(obj, dict):
        return {k: without_timing(v) for k, v in obj.items() if k not in ("time_s", "intervals")}
    if isinstance(obj, list):
        return [without_timing(v) for v in obj]
    return obj


def test_published_names_are_those_of_the_flat_layout():
    from sqp_tan.world.dem import GridTerrain
    from sqp_tan.world.terrain import DefaultTerrain

    assert published_name(DefaultTerrain) == "sqp_tan.terrain.DefaultTerrain"
    assert published_name(GridTerrain) == "sqp_tan.dem.GridTerrain"
    assert published_name(np.ndarray) == "numpy.ndarray"


def test_a_campaign_of_the_flat_layout_resumes_with_nothing_recomputed(tmp_path, capsys,
                                                                       monkeypatch):
    """Under the version that wrote it, the move alone recomputes nothing. (Release 0.2
    moves numbers, the compiled evaluation among them, so under its own version number
    the same files are recomputed: see the next test.)"""
    import sqp_tan

    monkeypatch.setattr(sqp_tan, "__version__", "0.1.0")
    out = tmp_path / "camp"
    shutil.copytree(DATA, out)
    before = {f.name: f.read_bytes() for f in (out / "runs").glob("*.npz")}
    assert len(before) == 2
    assert cli.main([*ARGS, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "0 run(s) computed, 2 reused" in captured.out
    assert "recomputed" not in captured.err
    after = {f.name: f.read_bytes() for f in (out / "runs").glob("*.npz")}
    assert after == before                            # not rewritten
    old, new = (json.loads((d / "summary.json").read_text()) for d in (DATA, out))
    assert without_timing(new) == without_timing(old)


def test_under_a_new_version_they_are_recomputed(tmp_path, capsys):
    from sqp_tan.campaign.runner import RunFileVerdict

    out = tmp_path / "camp"
    shutil.copytree(DATA, out)
    assert cli.main([*ARGS, "--out", str(out)]) == 0
    captured = capsys.readouterr()
    assert "2 run(s) computed, 0 reused" in captured.out
    assert f"2 run(s) recomputed: {RunFileVerdict.VERSION_CHANGED}" in captured.err


def test_the_same_runs_computed_again_are_bit_identical(tmp_path, monkeypatch):
    """Computed afresh by today's code on the flat layout's evaluation path, the runs
    equal the flat layout's arrays.

    The compiled evaluation (``ParticleOCP(backend="numba")``, the default for linear
    dynamics since 0.2) agrees with the NumPy path to about 1e-15, and the closed
    loop amplifies such differences in some fisher flights; forced onto the NumPy
    reference path, every array is bit-identical to the file written before the move.
    """
    import sqp_tan.planning.problem as problem

    monkeypatch.setattr(problem, "resolve_backend", lambda ocp, backend: "reference")
    out = tmp_path / "fresh"
    assert cli.main([*ARGS, "--quiet", "--out", str(out)]) == 0
    for name in ("fisher_0000.npz", "straight_0000.npz"):
        a, b = RunResult.load(DATA / "runs" / name), RunResult.load(out / "runs" / name)
        for f in RUN_ARRAYS:
            if f.unit == "s":                       # timings differ from run to run
                continue
            np.testing.assert_array_equal(getattr(b, f.name), getattr(a, f.name), f.name)
        assert (b.events, b.scenario) == (a.events, a.scenario)
        # the digests of the scenario, the terrain and the options are the flat layout's;
        # only the package version differs (and with it the hash of all four)
        assert {k: v for k, v in b.provenance.items() if k != "version"} == \
            {k: v for k, v in a.provenance.items() if k != "version"}
