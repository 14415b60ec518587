"""A campaign's summary.json reads back as its scenario after the folder is moved."""

from __future__ import annotations

import json
import os
import shutil

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.errors import TerrainFileError
from sqp_tan.world.grid_files import save_terrain_npz


def small_map(path, bump=0.0):
    x = np.linspace(0.0, 2000.0, 21)
    y = np.linspace(0.0, 2000.0, 21)
    z = 100.0 + 0.02 * x[None, :] + 10.0 * np.sin(y[:, None] / 300.0)
    z[3, 4] += bump
    save_terrain_npz(path, x, y, z)
    return path


@pytest.fixture()
def moved(tmp_path, monkeypatch):
    """A campaign flown from folder A (terrain A/maps/m.npz, output A/out), then A moved to B."""
    a = tmp_path / "A"
    (a / "maps").mkdir(parents=True)
    small_map(a / "maps" / "m.npz")
    monkeypatch.chdir(a)
    sc = Scenario.default(T=3, N=100, Ns=5, runs=1, seed=1, terrain="maps/m.npz")
    sc = sc.placed_on(sc.terrain_model())
    run_campaign(sc, "straight", "out", progress=False)
    summary = json.loads((a / "out" / "summary.json").read_text())
    b = tmp_path / "B"
    shutil.move(str(a), str(b))
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    return sc, summary, b


def test_summary_records_the_terrain_paths(moved):
    _, summary, _ = moved
    rec = summary["scenario"]["terrain_paths"]
    assert rec["given"] == "maps/m.npz"
    assert rec["relative_to_summary"] == os.path.join("..", "maps", "m.npz")
    assert rec["absolute"].endswith(os.path.join("A", "maps", "m.npz"))
    assert len(rec["digest"]) == 16


def test_load_scenario_from_a_moved_summary(moved):
    sc, _, b = moved
    again = load_scenario(b / "out" / "summary.json")
    assert os.path.samefile(again.terrain, b / "maps" / "m.npz")
    # the same scenario flown (the summary records the estimator and the planning-set
    # rule that "auto" resolved to)
    from sqp_tan.loop.provenance import record_dict

    a, b_ = record_dict(again), record_dict(sc)
    for d in (a, b_):
        d.pop("terrain")
    assert a == b_
    with np.load(b / "maps" / "m.npz") as f:
        np.testing.assert_array_equal(again.terrain_model().z, f["z"])


def test_a_changed_map_is_refused(moved):
    _, _, b = moved
    small_map(b / "maps" / "m.npz", bump=3.0)
    with pytest.raises(TerrainFileError, match="digest differs"):
        load_scenario(b / "out" / "summary.json")


def test_a_lost_map_is_reported(moved):
    _, _, b = moved
    (b / "maps" / "m.npz").unlink()
    with pytest.raises(TerrainFileError, match="none of its recorded paths"):
        load_scenario(b / "out" / "summary.json")
