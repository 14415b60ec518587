"""The xarray view of a campaign (open_campaign) and its netCDF export."""

from __future__ import annotations

import json
import re
import subprocess
import sys

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError

xr = pytest.importorskip("xarray", reason="xarray is the optional extra [analysis]")

from sqp_tan.campaign.analysis import open_campaign, write_netcdf  # noqa: E402


@pytest.fixture(scope="module")
def campaign(tmp_path_factory):
    out = tmp_path_factory.mktemp("camp")
    sc = Scenario.default(T=3, N=100, Ns=8, runs=2, seed=3)
    return run_campaign(sc, out=out, progress=False)


def test_dataset_layout_and_values(campaign):
    from sqp_tan.loop.record import RunResult

    ds = open_campaign(campaign.out)
    assert dict(ds.sizes) == {"policy": 2, "run": 2, "k": 4, "l": 3, "state": 6,
                              "control": 3, "event": ds.sizes["event"], "component": 3,
                              "interval": 2}
    assert list(ds.policy.values) == ["fisher", "straight"]
    assert list(ds.state.values) == ["x1", "x2", "x3", "v1", "v2", "v3"]
    assert bool(ds.present.all())
    for p in ("fisher", "straight"):
        for r in (0, 1):
            rec = RunResult.load(campaign.run_files[p][r])
            one = ds.sel(policy=p, run=r)
            np.testing.assert_array_equal(one.x_true.values, rec.x_true)
            np.testing.assert_array_equal(one.error.values, rec.x_est - rec.x_true)
            np.testing.assert_array_equal(one.u.values, rec.u)
            np.testing.assert_array_equal(one.scp_nit.values, rec.scp_nit)
            np.testing.assert_array_equal(one.P_diag.values,
                                          np.diagonal(rec.P, axis1=1, axis2=2))
            assert int(one.events.sel(event="seeded_solves")) == rec.events["seeded_solves"]
    sc = json.loads(ds.attrs["scenario"])
    assert sc["T"] == 3 and ds.attrs["scenario_hash"] == campaign.summary["scenario"][
        "scenario_hash"]
    assert ds.attrs["sqp_tan_version"] == ds.attrs["summary_sqp_tan_version"]


def test_recomputes_the_summary(campaign):
    ds = open_campaign(campaign.out)
    err_h = ds.error.sel(state=["x1", "x2"])
    rmse_h = np.sqrt((err_h ** 2).sum("state").mean("run"))
    for p in ("fisher", "straight"):
        pol = campaign.summary["policies"][p]
        np.testing.assert_allclose(float(rmse_h.sel(policy=p).isel(k=-1)),
                                   pol["rmse_horizontal_final"], rtol=1e-12)
        np.testing.assert_allclose(float(ds.target_miss.sel(policy=p).mean()),
                                   pol["target_miss_m"]["mean"], rtol=1e-12)


def test_missing_pair_is_filled(campaign, tmp_path):
    import shutil

    shutil.copytree(campaign.out / "runs", tmp_path / "runs")
    (tmp_path / "runs" / "straight_0001.npz").unlink()
    (tmp_path / "runs" / "junk.npz").write_bytes(b"not a run")
    ds = open_campaign(tmp_path)
    assert ds.present.values.tolist() == [[True, True], [True, False]]
    assert np.isnan(ds.x_true.sel(policy="straight", run=1)).all()
    assert (ds.scp_nit.sel(policy="straight", run=1) == -1).all()
    assert "summary_sqp_tan_version" not in ds.attrs


def test_no_runs_is_a_clear_error(tmp_path):
    with pytest.raises(ParameterError, match="no complete run file"):
        open_campaign(tmp_path)


def test_netcdf_round_trip(campaign, tmp_path):
    ds = open_campaign(campaign.out)
    path = write_netcdf(ds, tmp_path / "sub" / "c.nc", engine="scipy")
    back = xr.open_dataset(path, engine="scipy")
    try:
        np.testing.assert_array_equal(back.x_est.values, ds.x_est.values)
        np.testing.assert_array_equal(back.scp_success.values.astype(bool),
                                      ds.scp_success.values)
        assert back.attrs["scenario"] == ds.attrs["scenario"]
        assert list(back.scp_status.values.ravel()) == list(ds.scp_status.values.ravel())
    finally:
        back.close()


def test_cli_export(campaign, tmp_path):
    from sqp_tan.cli import main

    nc = tmp_path / "campaign.nc"
    assert main(["export", str(campaign.out), "--netcdf", str(nc)]) == 0
    with xr.open_dataset(nc) as back:
        assert back.sizes["run"] == 2
    assert main(["export", str(tmp_path / "nothing"), "--netcdf", str(nc)]) == 2


def test_clear_error_without_xarray(tmp_path):
    code = ("import sys; sys.modules['xarray'] = None\n"
            "import sqp_tan\n"
            "try:\n    sqp_tan.open_campaign('.')\n"
            "except ImportError as e:\n    print(e)\n")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True, cwd=tmp_path).stdout
    assert "pip install 'sqp_tan[analysis]'" in out


# ----------------------------------------------------------------------------- export targets
def _campaign_files(out):
    return {p: p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


@pytest.mark.parametrize("target, match", [
    ("{camp}/summary.json", r"is a file of the campaign"),          # the reproducer
    ("{camp}/runs/fisher_0000.npz", r"is a file of the campaign"),  # the reproducer
    ("{camp}/runs/new.nc", r"is a file of the campaign"),           # not there yet: still refused
    ("{camp}/runs/../summary.json", r"is a file of the campaign"),  # another spelling
    ("{camp}/.sqp_tan.lock", r"is a file of the campaign"),
    ("{tmp}/link.nc", r"is a file of the campaign"),                # a symlink into runs/
    ("{tmp}/notes.txt", r"exists and is not a netCDF file; it is not replaced"),
    ("{tmp}", r"is a folder"),
    ("", r"must be a file path; got ''"),
    ("/dev/null", r"exists and is not a regular file"),
    ("{tmp}/afile/x.nc", r"afile' exists and is not a folder"),
    ("/proc/nope/x.nc", r"output folder '/proc/nope' is not writable"),
])
def test_export_target_is_checked_before_anything_is_written(campaign, tmp_path, capsys,
                                                              target, match):
    from sqp_tan.cli import main

    (tmp_path / "notes.txt").write_text("my notes")
    (tmp_path / "afile").write_text("a file")
    (tmp_path / "link.nc").symlink_to(campaign.out / "runs" / "straight_0000.npz")
    before = _campaign_files(campaign.out)
    target = target.format(camp=campaign.out, tmp=tmp_path)
    assert main(["export", str(campaign.out), "--netcdf", target]) == 2
    err = capsys.readouterr().err
    assert re.search(match, err), err
    assert err.startswith("sqp-tan: error:") and len(err.strip().splitlines()) == 1, err
    assert _campaign_files(campaign.out) == before
    assert (tmp_path / "notes.txt").read_text() == "my notes"


def test_write_netcdf_itself_refuses_the_campaigns_files(campaign):
    ds = open_campaign(campaign.out)
    with pytest.raises(ParameterError, match="is a file of the campaign"):
        write_netcdf(ds, campaign.out / "runs" / "straight_0001.npz")
    with pytest.raises(ParameterError, match="is a file of the campaign"):
        write_netcdf(ds, campaign.out / "summary.json")
    with pytest.raises(ParameterError, match="not a netCDF file"):
        write_netcdf(ds, campaign.out / "trajectories.png") if (
            campaign.out / "trajectories.png").write_bytes(b"\x89PNG") else None


def test_an_earlier_export_is_replaced(campaign, tmp_path):
    nc = tmp_path / "c.nc"
    ds = open_campaign(campaign.out)
    write_netcdf(ds, nc, engine="scipy")
    write_netcdf(ds.isel(run=[0]), nc, engine="scipy")    # a netCDF file may be replaced
    with xr.open_dataset(nc, engine="scipy") as back:
        assert back.sizes["run"] == 1


def test_a_failed_export_leaves_the_old_file_intact(campaign, tmp_path, monkeypatch, capsys):
    """A write that fails midway (a full disk) leaves the good file and no temporary."""
    import errno

    from sqp_tan.cli import main

    nc = tmp_path / "old.nc"
    assert main(["export", str(campaign.out), "--netcdf", str(nc)]) == 0
    good = nc.read_bytes()

    def torn(self, path, **kw):   # the encoder fails midway (a file or a buffer)
        if hasattr(path, "write"):
            path.write(b"CDF\x01 torn")
        else:
            with open(path, "wb") as fh:
                fh.write(b"CDF\x01 torn")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(xr.Dataset, "to_netcdf", torn)
    capsys.readouterr()
    assert main(["export", str(campaign.out), "--netcdf", str(nc)]) == 2
    err = capsys.readouterr().err
    assert "no space left on the device" in err and "left as it was" in err, err
    assert nc.read_bytes() == good
    assert not list(tmp_path.glob(".tmp_*"))


def test_a_file_size_limit_leaves_the_old_file_intact(campaign, tmp_path):
    """The reproducer's ``ulimit -f``: a real write error from the kernel, in a child."""
    resource = pytest.importorskip("resource")
    nc = tmp_path / "old.nc"
    write_netcdf(open_campaign(campaign.out), nc, engine="scipy")
    good = nc.read_bytes()
    assert len(good) > 4096

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (4096, 4096))

    res = subprocess.run([sys.executable, "-m", "sqp_tan", "export", str(campaign.out),
                          "--netcdf", str(nc)], capture_output=True, text=True,
                         preexec_fn=limit, env={**__import__("os").environ,
                                                "PYTHONDONTWRITEBYTECODE": "1"})
    assert res.returncode == 2, res.stderr
    assert "Traceback" not in res.stderr and "cannot write" in res.stderr, res.stderr
    assert nc.read_bytes() == good
    assert not list(tmp_path.glob(".tmp_*"))


def test_a_failed_figure_save_leaves_the_old_png(tmp_path, monkeypatch):
    """Every PNG goes through finish_figure: a temporary file, then a rename."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from sqp_tan.world.style import finish_figure

    png = tmp_path / "fig.png"
    fig = plt.figure()
    finish_figure(fig, png)
    good = png.read_bytes()
    assert good.startswith(b"\x89PNG")

    def torn(self, fname, **kw):
        with open(fname, "wb") as fh:
            fh.write(b"\x89PNG torn")
        raise OSError("disk full")

    monkeypatch.setattr(type(fig), "savefig", torn)
    with pytest.raises(OSError, match="disk full"):
        finish_figure(fig, png)
    plt.close(fig)
    assert png.read_bytes() == good
    assert not list(tmp_path.glob(".tmp_*"))
