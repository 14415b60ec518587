"""Parameter sweeps: grids refused before any work, common random numbers, resume."""

from __future__ import annotations

import json

import numpy as np
import pytest

import sqp_tan.campaign.runner as runner
from sqp_tan import cli
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.campaign.sweep import check_grid, open_sweep, parse_grid, point_folder, run_sweep
from sqp_tan.errors import ParameterError
from sqp_tan.loop.record import RunResult

BASE = dict(T=3, N=100, Ns=5, runs=3, seed=2)
GRID = {"beta": [1e-3, 1e-2], "R": [49.0, 100.0]}


def test_parse_grid():
    assert parse_grid(["beta=1e-3,3e-3", "estimator=pf,mpf", "seeded_starts=true,false"]) == {
        "beta": [0.001, 0.003], "estimator": ["pf", "mpf"], "seeded_starts": [True, False]}
    with pytest.raises(ParameterError, match="KEY=V1"):
        parse_grid(["beta"])
    with pytest.raises(ParameterError, match="twice"):
        parse_grid(["beta=1", "beta=2"])


@pytest.mark.parametrize("grid, match", [
    ({}, "at least one key"),
    ({"nosuch": [1, 2]}, "unknown scenario key 'nosuch'"),
    ({"seed": [0, 1]}, "cannot vary 'seed'"),
    ({"beta": []}, "non-empty list"),
    ({"beta": [1e-3, 1e-3]}, "lists a value twice"),
    ({"beta": [1e-3, -1.0]}, "sweep point beta=-1.0"),
])
def test_bad_grids_are_refused(grid, match):
    with pytest.raises(ParameterError, match=match):
        check_grid(Scenario.default(**BASE), grid)


def test_bad_grid_on_the_command_line_does_no_work(tmp_path, capsys):
    out = tmp_path / "sw"
    code = cli.main(["sweep", "--grid", "beta=1e-3,1e-3", "--T", "3", "--runs", "1",
                     "--out", str(out)])
    assert code == 2
    err = capsys.readouterr().err
    assert "lists a value twice" in err and "Traceback" not in err
    assert not out.exists() or not any(out.iterdir())


@pytest.fixture(scope="module")
def sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep")
    return run_sweep(Scenario.default(**BASE), GRID, out=out, progress=False)


def test_every_point_is_a_campaign_on_the_same_worlds(sweep):
    assert len(sweep.points) == 4 and sweep.computed == 4 * 2 * 3
    folders = [p["folder"] for p in sweep.points]
    assert folders[0] == point_folder({"beta": 1e-3, "R": 49.0}) == "beta=0.001__R=49.0"
    runs = [RunResult.load(sweep.out / f / "runs" / "straight_0001.npz") for f in folders]
    for r in runs[1:]:                       # common random numbers
        np.testing.assert_array_equal(r.x_true[0], runs[0].x_true[0])
        np.testing.assert_array_equal(r.process_noise, runs[0].process_noise)
        R0, R = runs[0].scenario["R"], r.scenario["R"]
        np.testing.assert_allclose(r.measurement_noise / np.sqrt(R),
                                   runs[0].measurement_noise / np.sqrt(R0), rtol=1e-12)
    doc = json.loads((sweep.out / "sweep.json").read_text())
    assert doc["grid"] == GRID and len(doc["points"]) == 4
    rows = (sweep.out / "sweep.csv").read_text().splitlines()
    assert len(rows) == 5 and rows[0].startswith("folder,beta,R,ratio_rmse_horizontal_time_avg")
    for rec in doc["points"]:
        summ = json.loads((sweep.out / rec["folder"] / "summary.json").read_text())
        assert rec["comparison"]["rmse_horizontal_time_avg"] == \
            summ["comparison"]["rmse_horizontal_time_avg"]
        assert rec["comparison"]["rmse_horizontal_time_avg_interval"] == \
            summ["comparison"]["intervals"]["rmse_horizontal_time_avg"]


def test_open_sweep_has_one_dimension_per_key(sweep):
    pytest.importorskip("xarray")
    ds = open_sweep(sweep.out)
    assert ds["ratio_rmse_horizontal_time_avg"].dims == ("beta", "R")
    assert list(ds.beta.values) == GRID["beta"] and list(ds.R.values) == GRID["R"]
    assert ds["rmse_horizontal_time_avg"].dims == ("policy", "beta", "R")
    rec = sweep.points[3]
    assert float(ds["ratio_rmse_horizontal_time_avg"].sel(beta=1e-2, R=100.0)) == \
        rec["comparison"]["rmse_horizontal_time_avg"]


def test_an_interrupted_sweep_resumes_without_redoing_finished_points(tmp_path, monkeypatch,
                                                                        sweep):
    out = tmp_path / "sw"
    real = runner.run_campaign
    calls = []

    def interrupted(sc, *a, **kw):                # Ctrl-C during the third point
        calls.append(sc)
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(sc, *a, **kw)

    monkeypatch.setattr(runner, "run_campaign", interrupted)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(Scenario.default(**BASE), GRID, out=out, progress=False)
    assert not (out / "sweep.json").exists()
    monkeypatch.setattr(runner, "run_campaign", real)
    again = run_sweep(Scenario.default(**BASE), GRID, out=out, progress=False)
    assert [(p["computed"], p["reused"]) for p in again.points] == \
        [(0, 6), (0, 6), (6, 0), (6, 0)]
    # the same numbers as the uninterrupted sweep
    for a, b in zip(again.points, sweep.points, strict=True):
        assert a["comparison"] == b["comparison"]


def test_sweep_command_and_toml_table(tmp_path, capsys):
    cfg = tmp_path / "s.toml"
    cfg.write_text("T = 3\nN = 100\nNs = 5\nruns = 3\n\n[sweep]\nbeta = [1e-3, 1e-2]\n")
    out = tmp_path / "sw"
    assert cli.main(["sweep", "--config", str(cfg), "--no-plots", "--out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "2 point(s), 12 run(s) computed, 0 reused" in text
    assert cli.main(["run", "--config", str(cfg), "--no-plots", "-q",
                     "--out", str(tmp_path / "r")]) == 0        # run ignores [sweep]
    assert cli.main(["sweep", "--config", str(cfg), "-q", "--out", str(out)]) == 0
    assert (out / "sweep.png").is_file()
    doc = json.loads((out / "sweep.json").read_text())
    assert [p["reused"] for p in doc["points"]] == [6, 6]
