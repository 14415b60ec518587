"""Hostile input, round 3 (issue 27): each cause at its mechanism, with a variation.

The one-line-error tables of the library and of the CLI are in ``test_bad_input.py``
(``ROUND3``, ``CLI_ROUND3``); this file holds the cases that need state: a campaign
on disk, a map edited in place, a process that is killed.
"""

from __future__ import annotations

import io
import os

import numpy as np
import pytest

from sqp_tan import cli
from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError, SqpTanWarning


def small_map_bytes(bump: float = 0.0) -> bytes:
    x = np.linspace(0.0, 2000.0, 21)
    y = np.linspace(0.0, 2000.0, 21)
    X, Y = np.meshgrid(x, y)
    z = 100.0 + 30.0 * np.sin(X / 300.0) * np.cos(Y / 400.0) + bump
    buf = io.BytesIO()
    np.savez(buf, x=x, y=y, z=z)
    return buf.getvalue()


def edit_in_place(path, data: bytes) -> None:
    """Rewrite ``path``'s bytes in place: same size, same inode, mtime restored."""
    st = os.stat(path)
    assert len(data) == st.st_size
    with open(path, "r+b") as fh:
        fh.write(data)
    os.utime(path, ns=(st.st_atime_ns, st.st_mtime_ns))
    after = os.stat(path)
    assert (after.st_size, after.st_mtime_ns, after.st_ino) == (st.st_size, st.st_mtime_ns,
                                                                st.st_ino)


# ----------------------------------------------------------------------------- item 11
def test_a_map_edited_in_place_is_not_served_stale_by_the_next_campaign(tmp_path):
    terrain = tmp_path / "map.npz"
    terrain.write_bytes(small_map_bytes())
    sc = Scenario.default(T=3, N=100, Ns=5, runs=1, seed=7, terrain=str(terrain))
    sc = sc.placed_on(sc.terrain_model())
    out = tmp_path / "o"
    assert run_campaign(sc, "straight", out, progress=False).computed == 1
    z0 = float(sc.terrain_model().height(np.array([1000.0, 1000.0])))
    edit_in_place(terrain, small_map_bytes(bump=300.0))
    with pytest.warns(SqpTanWarning, match="terrain contents changed"):
        again = run_campaign(sc, "straight", out, progress=False)
    assert again.computed == 1
    assert float(sc.terrain_model().height(np.array([1000.0, 1000.0]))) == pytest.approx(z0 + 300.0)


def test_the_terrain_cache_is_keyed_on_the_bytes_not_the_stat(tmp_path, monkeypatch):
    """Variation: even with every stat field frozen (a file system with coarse
    timestamps), the next campaign's first look hashes the bytes again."""
    import sqp_tan.campaign.scenario as scen

    terrain = tmp_path / "m.npz"
    terrain.write_bytes(small_map_bytes())
    frozen = os.stat(terrain)
    real_stat = os.stat
    monkeypatch.setattr(scen.os, "stat",
                        lambda p, *a, **k: frozen if os.fspath(p) == str(terrain)
                        else real_stat(p, *a, **k))
    sc = Scenario.default(terrain=str(terrain))
    first = sc.terrain_model()
    z0 = float(first.height(np.array([1000.0, 1000.0])))
    assert sc.terrain_model() is first                      # cached while nothing changed
    edit_in_place(terrain, small_map_bytes(bump=-50.0))
    scen.forget_file_digests()                              # what run_campaign does first
    assert float(sc.terrain_model().height(np.array([1000.0, 1000.0]))) == pytest.approx(z0 - 50.0)


# ----------------------------------------------------------------------------- items 8, 10
@pytest.mark.parametrize("kw, match", [
    (dict(resume="no"), r"resume must be true or false; got 'no'"),     # the reproducer
    (dict(resume=0), r"resume must be true or false; got 0"),
    (dict(resume=None), r"resume must be true or false; got None"),
    (dict(accept_versions="yes"), r"accept_versions must be true or false; got 'yes'"),
    (dict(progress="off"), r"progress must be true or false; got 'off'"),
])
def test_run_campaign_refuses_a_non_boolean_switch_before_any_work(kw, match, tmp_path):
    out = tmp_path / "o"
    with pytest.raises(ParameterError, match=match):
        run_campaign(Scenario.default(T=2, N=30, Ns=5, runs=1), "straight", out, **kw)
    assert not out.exists()


def test_run_sweep_refuses_resume_no_before_any_folder(tmp_path):
    from sqp_tan.campaign.sweep import run_sweep

    with pytest.raises(ParameterError, match=r"resume must be true or false; got 'no'"):
        run_sweep(Scenario.default(T=2, N=30, Ns=5, runs=1), {"R": [50.0, 100.0]},
                  "straight", tmp_path / "s", resume="no")
    assert not (tmp_path / "s").exists()


@pytest.mark.parametrize("policies", ["fisher", ("fisher", "straight")])
def test_fisher_with_beta_zero_is_refused(policies, tmp_path):
    with pytest.raises(ParameterError, match=r"policy 'fisher' with beta=0 .*straight"):
        run_campaign(Scenario.default(T=2, N=30, Ns=5, runs=1, beta=0.0), policies,
                     tmp_path / "o", progress=False)
    assert not (tmp_path / "o").exists()


def test_a_sweep_with_a_beta_zero_point_is_refused_up_front(tmp_path):
    from sqp_tan.campaign.sweep import run_sweep

    with pytest.raises(ParameterError, match=r"sweep point beta=0.*policy 'fisher' with beta"):
        run_sweep(Scenario.default(T=2, N=30, Ns=5, runs=1), {"beta": [0.0, 0.01]},
                  ("fisher", "straight"), tmp_path / "s")
    assert not (tmp_path / "s").exists()


def test_cli_fisher_beta_zero_exits_2(tmp_path, capsys):
    code = cli.main(["run", "--policy", "fisher", "--beta", "0", "--T", "2", "--particles",
                     "30", "--ns", "5", "--runs", "1", "--out", str(tmp_path / "o"), "-q",
                     "--no-plots"])
    err = capsys.readouterr().err
    assert code == 2 and "--policy straight" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o" / "runs" / "fisher_0000.npz").exists()
    # beta = 0 with the straight policy alone is the documented way to fly straight
    assert cli.main(["run", "--policy", "straight", "--beta", "0", "--T", "2", "--particles",
                     "30", "--ns", "5", "--runs", "1", "--out", str(tmp_path / "s"), "-q",
                     "--no-plots"]) == 0
