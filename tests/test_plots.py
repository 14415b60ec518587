"""The plotting functions draw into the caller's axes (``ax=``) and return the figure."""

from __future__ import annotations

import pytest

pytest.importorskip("matplotlib")

from matplotlib.figure import Figure  # noqa: E402

from sqp_tan import plots  # noqa: E402
from sqp_tan.campaign.runner import run_campaign  # noqa: E402
from sqp_tan.campaign.scenario import Scenario  # noqa: E402
from sqp_tan.campaign.summary import load_runs
from sqp_tan.errors import ParameterError  # noqa: E402
from sqp_tan.world.terrain import DefaultTerrain  # noqa: E402


@pytest.fixture(scope="module")
def camp(tmp_path_factory):
    sc = Scenario.default(T=2, dt=20.0, N=60, Ns=5, runs=1, seed=4)  # 250 m/s
    res = run_campaign(sc, out=tmp_path_factory.mktemp("p"), progress=False)
    groups = load_runs(f for fs in res.run_files.values() for f in fs)
    return res.summary, groups


def test_each_plot_draws_into_given_axes(camp, tmp_path):
    summary, groups = camp
    fig = Figure(layout="constrained")
    grid = fig.subplots(3, 2)
    first = {p: g[0] for p, g in groups.items()}
    calls = [
        (plots.plot_trajectories, (first, DefaultTerrain()), dict(resolution=20), grid[0]),
        (plots.plot_rmse, (summary,), {}, grid[1]),
        (plots.plot_scp, (groups,), {}, list(grid[2])),
    ]
    for fn, args, kw, axes in calls:
        assert fn(*args, ax=axes, **kw) is fig
        assert all(a.has_data() for a in axes), fn.__name__
    out = tmp_path / "panel.png"
    other = Figure()
    ax = other.subplots()
    assert plots.plot_nees(summary, out, ax=ax) is other and ax.has_data()
    assert out.stat().st_size > 0


def test_subfigure_axes_save_the_whole_figure(camp, tmp_path):
    summary, _ = camp
    fig = Figure()
    sf = fig.subfigures(1, 2)
    ax = sf[1].subplots()
    # the figure holding the axes (matplotlib >= 3.9: the root figure, before: the subfigure)
    assert plots.plot_nees(summary, tmp_path / "n.png", ax=ax) in (fig, sf[1])
    assert (tmp_path / "n.png").stat().st_size > 0


def test_new_figure_without_ax(camp):
    summary, _ = camp
    fig = plots.plot_rmse(summary)
    assert isinstance(fig, Figure) and len(fig.axes) == 2


@pytest.mark.parametrize("n_axes", [1, 3])
def test_wrong_number_of_axes(camp, n_axes):
    summary, _ = camp
    axes = Figure().subplots(1, n_axes, squeeze=False)[0]
    with pytest.raises(ParameterError, match="plot_rmse draws 2 panel"):
        plots.plot_rmse(summary, ax=axes)
