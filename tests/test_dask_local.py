"""``--dask local:N``: a campaign on a process LocalCluster gives bit-identical run files."""

from __future__ import annotations

import numpy as np
import pytest

from sqp_tan.campaign.runner import run_campaign
from sqp_tan.campaign.scenario import Scenario
from sqp_tan.errors import ParameterError

# arrays that measure time, the only ones allowed to differ between two runs
TIMING = {"wall_time", "step_time", "scp_time", "solver_time", "cvxpy_time", "linearize_time"}


def tiny() -> Scenario:
    return Scenario.default(T=2, dt=20.0, N=60, Ns=5, runs=1, seed=11)  # 250 m/s


@pytest.mark.dask
def test_process_local_cluster_is_bit_identical(tmp_path):
    pytest.importorskip("distributed")
    serial = run_campaign(tiny(), out=tmp_path / "serial", progress=False)
    dask = run_campaign(tiny(), out=tmp_path / "dask", dask_address="local:1",
                        progress=False)
    assert dask.computed == 2
    for p in ("fisher", "straight"):
        (f1,), (f2,) = serial.run_files[p], dask.run_files[p]
        with np.load(f1) as a, np.load(f2) as b:
            assert a.files == b.files
            for k in set(a.files) - TIMING:
                np.testing.assert_array_equal(a[k], b[k], err_msg=f"{f1.name}: {k}")


@pytest.mark.dask
@pytest.mark.parametrize("address", ["local:0", "local:x", "local:-1"])
def test_bad_local_address(tmp_path, address):
    pytest.importorskip("distributed")
    with pytest.raises(ParameterError, match="local:N"):
        run_campaign(tiny(), out=tmp_path, dask_address=address, progress=False)


def test_an_unreachable_scheduler_is_reported_as_such(tmp_path, capsys):
    dask = pytest.importorskip("dask")
    pytest.importorskip("distributed")
    from sqp_tan import cli

    with dask.config.set({"distributed.comm.timeouts.connect": "2s"}):
        code = cli.main(["run", "--T", "2", "--particles", "50", "--ns", "4", "--runs", "1",
                         "--no-plots", "-q", "--dask", "tcp://127.0.0.1:1",
                         "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "cannot reach the Dask scheduler at 'tcp://127.0.0.1:1'" in err
    assert "cannot write the results" not in err and "Traceback" not in err
