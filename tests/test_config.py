"""TOML scenario files: relative paths, and files that mean what they say."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.campaign.scenario import Scenario, load_scenario
from sqp_tan.world.dynamics import acceleration_noise_cov
from sqp_tan.world.grid_files import save_terrain_npz


def _map(path, rng):
    x = np.linspace(0.0, 3000.0, 16)
    y = np.linspace(-1000.0, 1000.0, 12)
    z = 50.0 + 5.0 * rng.standard_normal((y.size, x.size))
    save_terrain_npz(path, x, y, z)


def _same(a: Scenario, b: Scenario) -> None:
    da, db = a.to_dict(), b.to_dict()
    assert da.keys() == db.keys()
    for k in da:
        if isinstance(da[k], list):
            np.testing.assert_array_equal(np.asarray(da[k]), np.asarray(db[k]), err_msg=k)
        else:
            assert da[k] == db[k], k


def test_relative_terrain_resolves_against_the_toml_folder(tmp_path, monkeypatch):
    (tmp_path / "study" / "maps").mkdir(parents=True)
    _map(tmp_path / "study" / "maps" / "hills.npz", np.random.default_rng(0))
    cfg = tmp_path / "study" / "scenario.toml"
    cfg.write_text('terrain = "maps/hills.npz"\nT = 3\n')
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)
    sc = load_scenario(cfg)
    assert sc.terrain == str(tmp_path / "study" / "maps" / "hills.npz")
    assert sc.terrain_model().extent[1] == pytest.approx(3000.0)
    # a command-line override stays relative to the current directory
    _map(elsewhere / "mine.npz", np.random.default_rng(1))
    assert load_scenario(cfg, terrain="mine.npz").terrain == "mine.npz"
    # a registered name is not a path
    cfg.write_text('terrain = "default"\n')
    assert load_scenario(cfg).terrain == "default"


def test_cli_config_with_relative_terrain(tmp_path, monkeypatch, capsys):
    from sqp_tan.cli import main

    (tmp_path / "cfg").mkdir()
    _map(tmp_path / "cfg" / "m.npz", np.random.default_rng(2))
    (tmp_path / "cfg" / "s.toml").write_text('terrain = "m.npz"\n')
    monkeypatch.chdir(tmp_path)
    code = main(["run", "--config", "cfg/s.toml", "--policy", "straight", "--runs", "1",
                 "--T", "2", "--particles", "50", "--ns", "5", "--no-plots", "--quiet",
                 "--out", "o"])
    assert code == 0, capsys.readouterr().err


def test_to_toml_writes_the_user_parameters(tmp_path):
    sc = Scenario.default(T=4, sigma_a=0.05, start=(100.0, 20.0))
    text = sc.to_toml(tmp_path / "s.toml")
    keys = {line.split(" = ")[0] for line in text.splitlines() if " = " in line}
    assert "sigma_a" in keys and "Q" not in keys and "start" in keys
    _same(load_scenario(tmp_path / "s.toml"), sc)
    # editing sigma_a in the written file changes the process noise
    edited = tmp_path / "e.toml"
    edited.write_text(text.replace("sigma_a = 0.05", "sigma_a = 0.2"))
    again = load_scenario(edited)
    np.testing.assert_allclose(again.Q, acceleration_noise_cov(sc.dt, 0.2, "discrete"),
                               rtol=0, atol=0)
    # editing start moves the start
    (tmp_path / "m.toml").write_text(text.replace("start = [100.0,", "start = [555.0,"))
    assert load_scenario(tmp_path / "m.toml").m0[0] == 555.0


def test_to_toml_keeps_a_user_q(tmp_path):
    q = np.diag([1.0, 2.0, 3.0, 0.1, 0.2, 0.3])
    sc = Scenario.default(Q=q)
    assert "Q = " in sc.to_toml()
    sc.to_toml(tmp_path / "q.toml")
    np.testing.assert_array_equal(load_scenario(tmp_path / "q.toml").Q, q)


def test_to_toml_terrain_file_round_trip(tmp_path, monkeypatch):
    _map(tmp_path / "hills.npz", np.random.default_rng(3))
    monkeypatch.chdir(tmp_path)
    sc = load_scenario(None, terrain="hills.npz", T=3)
    (tmp_path / "out").mkdir()
    sc.to_toml(tmp_path / "out" / "s.toml")
    assert 'terrain = "../hills.npz"' in (tmp_path / "out" / "s.toml").read_text()
    back = load_scenario(tmp_path / "out" / "s.toml")
    np.testing.assert_array_equal(back.terrain_model().z, sc.terrain_model().z)
    np.testing.assert_array_equal(back.m0, sc.m0)
