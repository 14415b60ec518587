"""The xarray view of a campaign (open_campaign) and its netCDF export."""

from __future__ import annotations

import json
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
                              "control": 3, "event": ds.sizes["event"]}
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
